"""
The step progress bar of ``sb3-course compare`` for runs that train on this machine: each run's steps are read from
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
