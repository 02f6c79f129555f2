"""Callbacks that stop or record a run, and logging: a writer that keeps every dump, ``progress.csv`` rows."""

import csv
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger


class StopAfter(BaseCallback):
    """Returns False at its ``n_calls``-th call; counts the calls that come after it (there must be none)."""

    def __init__(self, n_calls: int):
        super().__init__()
        self.stop_at = n_calls
        self.calls_after_stop = 0

    def _on_step(self) -> bool:
        if self.n_calls > self.stop_at:
            self.calls_after_stop += 1
        return self.n_calls < self.stop_at


class Recorder(BaseCallback):
    """Records copies of some locals of the collection loop at every step, and the policy's training mode then."""

    def __init__(self, *names: str):
        super().__init__()
        self.names = names
        self.records: list[dict[str, Any]] = []
        self.modes: list[bool] = []

    def _on_step(self) -> bool:
        self.records.append({name: np.array(self.locals[name], copy=True) for name in self.names})
        self.modes.append(self.model.policy.training)
        return True

    def stacked(self, name: str) -> np.ndarray:
        """:return: the recorded values of ``name``, concatenated over the steps"""
        return np.concatenate([record[name] for record in self.records])


class PredictEveryStep(BaseCallback):
    """Calls predict in the middle of the rollouts (as EvalCallback does)."""

    def _on_step(self) -> bool:
        self.model.predict(self.locals["new_obs"], deterministic=True)
        return True


class CaptureWriter(KVWriter):
    """Keeps every dump of the logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))

    def close(self) -> None:
        pass


def read_progress(folder: Path) -> list[dict[str, str]]:
    """The rows of the ``progress.csv`` of a logger configured with ``["csv"]``."""
    with open(folder / "progress.csv") as f:
        return list(csv.DictReader(f))


def learn_logged(
    model: BaseAlgorithm, total_timesteps: int, callback: BaseCallback | None = None, dump_at_end: bool = True
) -> dict[str, list[Any]]:
    """
    ``model.learn(total_timesteps, log_interval=1)`` with a logger that keeps every dump.

    :param dump_at_end: dump what was recorded after the last dump too
    :return: every value logged, by key, in the order of the dumps
    """
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(total_timesteps, callback=callback, log_interval=1)
    if dump_at_end:
        model.logger.dump(model.num_timesteps)
    logged: dict[str, list[Any]] = {}
    for dump in writer.dumps:
        for key, value in dump.items():
            logged.setdefault(key, []).append(value)
    return logged
