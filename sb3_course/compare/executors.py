"""
Where the runs of ``sb3-course compare`` train: ``LocalExecutor`` runs ``jobs`` subprocesses at a time on this
machine, in the runs' own log folders; ``RayExecutor`` runs each run as a Ray task (in a temporary folder on the
worker) and ships its result back as data, so that the workers need no shared filesystem, only sb3-course installed.
Both yield the results as the runs finish, and say when each run starts (the others wait for a CPU).

Ray starts its workers at a lower priority (a nice value above the driver's) and a subprocess inherits it: with
other work on the machine the runs would barely progress. The runs train at the nice value of the process that
started ``compare``: a local Ray runtime starts its workers at it, and each run sets it for its training subprocess.
"""

import contextlib
import tempfile
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Protocol

from sb3_course.compare.progress import POLL_SECONDS
from sb3_course.compare.runs import LOG_FILE, RunSpec, current_niceness, failed, log_tail, run_training

RAY_MISSING = '--executor ray needs Ray, which is not installed: pip install "sb3-course[ray]"'


OnStart = Callable[[RunSpec], None]


class Executor(Protocol):
    """
    Trains runs and yields ``(spec, result)`` as each finishes (results as :func:`run_training` returns them), calling
    ``on_start(spec)`` when a run starts training.
    """

    def run(
        self, runs: Sequence[tuple[RunSpec, Path]], on_start: OnStart | None = None
    ) -> Iterator[tuple[RunSpec, dict[str, Any]]]: ...


class LocalExecutor:
    """
    ``jobs`` runs at a time, each ``sb3-course train`` in a subprocess writing to its log folder.

    :param jobs: how many runs train at once
    """

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs

    def run(
        self, runs: Sequence[tuple[RunSpec, Path]], on_start: OnStart | None = None
    ) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
        """
        :param runs: the runs and their log folders
        :param on_start: called (from a thread of the pool) when a run starts
        :return: ``(spec, result)`` in the order the runs finish
        """

        def train(spec: RunSpec, folder: Path) -> dict[str, Any]:
            if on_start is not None:
                on_start(spec)
            return run_training(spec, folder)

        # threads only wait for their subprocess
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = {pool.submit(train, spec, folder): spec for spec, folder in runs}
            for future in as_completed(futures):
                yield futures[future], future.result()


def run_in_tempdir(spec: RunSpec, niceness: int | None = None, started: Any = None) -> dict[str, Any]:
    """
    The Ray task: one run in a temporary folder of the worker, deleted afterwards.

    :param spec: the run
    :param niceness: the nice value to train at (that of the driver; None: the worker's)
    :param started: a ``ray.util.queue.Queue`` that gets ``spec`` when the run starts (None: none)
    :return: its result, with the last lines of its log (``log_tail``) whatever the outcome, as its folder is gone
    """
    if started is not None:
        from ray.exceptions import RayError
        from ray.util.queue import Full

        # only the progress line needs it: a lost message must not fail the run
        with contextlib.suppress(RayError, Full):
            started.put_nowait(spec)
    with tempfile.TemporaryDirectory(prefix="sb3-course-compare-") as folder:
        result = run_training(spec, Path(folder), niceness)
        result["log_tail"] = log_tail(Path(folder) / LOG_FILE)
    return result


class RayExecutor:
    """
    Each run a Ray task of one CPU (each run trains on one thread), on the cluster at ``address``, or on a local Ray
    runtime of ``num_cpus`` CPUs when no address is given.

    :param address: the cluster's address (``ray start --head`` prints it; ``"auto"``: the cluster of this machine)
    :param num_cpus: CPUs of the local runtime (ignored with an address)
    :raises ImportError: with the one line saying how to install Ray, when it is not installed
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ImportError(RAY_MISSING) from None
        self.ray = ray
        self.address = address
        self.num_cpus = num_cpus

    def run(
        self, runs: Sequence[tuple[RunSpec, Path]], on_start: OnStart | None = None
    ) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
        """
        :param runs: the runs (their local log folders are not used: the runs train on the workers)
        :param on_start: called when a run starts on a worker (its message comes back through a Ray queue)
        :return: ``(spec, result)`` in the order the runs finish
        """
        if not runs:
            return
        ray = self.ray
        niceness = current_niceness()
        started_here = not ray.is_initialized()
        if started_here:
            if self.address is None:
                # Ray adds `worker_niceness` to the raylet's nice value (this process's) for its workers
                system_config = {} if niceness is None else {"worker_niceness": 0}
                ray.init(num_cpus=self.num_cpus, include_dashboard=False, log_to_driver=False, _system_config=system_config)
            else:
                ray.init(address=self.address, log_to_driver=False)
        from ray.util.queue import Empty, Queue

        started = None if on_start is None else Queue(actor_options={"num_cpus": 0})
        task = ray.remote(num_cpus=1)(run_in_tempdir)
        specs = {task.remote(spec, niceness, started): spec for spec, _ in runs}
        pending = list(specs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=POLL_SECONDS)
                if started is not None and on_start is not None:
                    with contextlib.suppress(Empty, ray.exceptions.RayError):
                        for spec in started.get_nowait_batch(started.qsize()):
                            on_start(spec)
                for ref in done:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as error:
                        # the task itself died (worker lost, out of memory, ...): no result came back
                        result = failed(specs[ref], f"Ray task failed: {type(error).__name__}: {error}")
                    yield specs[ref], result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started is not None:
                started.shutdown()
            if started_here:
                ray.shutdown()
