"""
The progress bars of ``sb3-course compare``: the runs bar (runs finished; how many train and how many wait for a CPU,
queued and not started yet), and for runs that train on this machine the steps bar: each run's steps are read from
its ``*.monitor.csv`` files (SB3's ``Monitor`` writes a row at the end of every training episode and flushes it), so
the bar needs nothing from the training subprocesses and lags by at most one episode per env.
"""

import contextlib
import threading
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from sb3_course.compare.runs import RunSpec

POLL_SECONDS = 2.0


def runs_status(training: int, waiting: int, last: str | None = None) -> str:
    """
    :param training: runs started and not finished
    :param waiting: runs queued for a CPU, not started yet
    :param last: the last run that finished
    :return: the runs bar's postfix, e.g. ``2 training, 3 waiting for a CPU; last done: a2c CartPole-v1 seed 0``
    """
    text = f"{training} training" + (f", {waiting} waiting for a CPU" if waiting else "")
    return text if last is None else f"{text}; last done: {last}"


class RunsProgress:
    """
    The ``runs`` bar: runs finished out of ``total``, and in its postfix the runs training and those waiting for a
    CPU. The executor says when each run starts (:meth:`started`, from any thread); a run that finishes without
    having been said to start (a lost message) counts as started.

    :param total: the runs to train
    """

    def __init__(self, total: int) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="runs", unit="run", disable=not total)
        self.total = total
        self._started: set[RunSpec] = set()
        self._finished: set[RunSpec] = set()
        self._last: str | None = None
        self._lock = threading.Lock()
        self._refresh()

    def status(self) -> str:
        """:return: the postfix text now (see :func:`runs_status`)"""
        with self._lock:
            training = len(self._started - self._finished)
            waiting = self.total - len(self._started | self._finished)
            return runs_status(training, waiting, self._last)

    def started(self, spec: RunSpec) -> None:
        """The run ``spec`` got a CPU and started training."""
        with self._lock:
            self._started.add(spec)
        self._refresh()

    def finished(self, spec: RunSpec) -> None:
        """The run ``spec`` finished (successfully or not)."""
        with self._lock:
            self._started.add(spec)
            self._finished.add(spec)
            self._last = f"{spec.algo} {spec.env} seed {spec.seed}"
        self.bar.update()
        self._refresh()

    def _refresh(self) -> None:
        self.bar.set_postfix_str(self.status())

    def close(self) -> None:
        """Close the bar."""
        self.bar.close()


def steps_done(folder: Path) -> int:
    """:return: the steps of the finished training episodes of the zoo run(s) under ``folder``"""
    total = 0
    for path in folder.rglob("*.monitor.csv"):
        with open(path, errors="replace") as file:
            for line in file:
                # rows are "r,l,t": skip the "#{...}" line, the header, and a row still being written
                fields = line.split(",")
                if len(fields) >= 3 and line.endswith("\n") and not line.startswith(("#", "r,")):
                    with contextlib.suppress(ValueError):
                        total += int(float(fields[1]))
    return total


class StepProgress:
    """
    A ``steps`` bar under the ``runs`` bar, updated every ``POLL_SECONDS`` from the runs' folders until closed.

    :param runs: the runs being trained and their (local) log folders
    :param position: the bar's line (0 is the ``runs`` bar)
    """

    def __init__(self, runs: Sequence[tuple[RunSpec, Path]], position: int = 1) -> None:
        from tqdm import tqdm

        budgets = [spec.n_timesteps for spec, _ in runs]
        total = None if None in budgets else sum(budgets)  # type: ignore[arg-type]
        self.bar = tqdm(total=total, desc="steps", unit="step", unit_scale=True, position=position, disable=not runs)
        self._running = dict(runs)
        self._finished_steps = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def finished(self, spec: RunSpec, result: dict[str, Any]) -> None:
        """Count a finished run with its full budget (or, when it failed, the steps its monitor files hold)."""
        with self._lock:
            folder = self._running.pop(spec, None)
            if folder is not None:
                self._finished_steps += result.get("n_timesteps") or steps_done(folder)
        self._refresh()

    def _refresh(self) -> None:
        with self._lock:
            running = list(self._running.values())
            finished = self._finished_steps
        self.bar.n = finished + sum(steps_done(folder) for folder in running if folder.exists())
        self.bar.refresh()

    def _poll(self) -> None:
        while not self._stop.wait(POLL_SECONDS):
            self._refresh()

    def __enter__(self) -> "StepProgress":
        self._thread.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        self._stop.set()
        self._thread.join()
        self.bar.close()
