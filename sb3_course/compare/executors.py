"""
Where the runs of ``sb3-course compare`` train: ``LocalExecutor`` runs ``jobs`` subprocesses at a time on this
machine, in the runs' own log folders; ``RayExecutor`` runs each run as a Ray task (in a temporary folder on the
worker) and ships its result back as data, so that the workers need no shared filesystem, only sb3-course installed.
Both yield the results as the runs finish.
"""

import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Protocol

from sb3_course.compare.runs import LOG_FILE, RunSpec, failed, log_tail, run_training

RAY_MISSING = '--executor ray needs Ray, which is not installed: pip install "sb3-course[ray]"'


class Executor(Protocol):
    """Trains runs and yields ``(spec, result)`` as each finishes (results as :func:`run_training` returns them)."""

    def run(self, runs: Sequence[tuple[RunSpec, Path]]) -> Iterator[tuple[RunSpec, dict[str, Any]]]: ...


class LocalExecutor:
    """
    ``jobs`` runs at a time, each ``sb3-course train`` in a subprocess writing to its log folder.

    :param jobs: how many runs train at once
    """

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs

    def run(self, runs: Sequence[tuple[RunSpec, Path]]) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
        """
        :param runs: the runs and their log folders
        :return: ``(spec, result)`` in the order the runs finish
        """
        # threads only wait for their subprocess
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = {pool.submit(run_training, spec, folder): spec for spec, folder in runs}
            for future in as_completed(futures):
                yield futures[future], future.result()


def run_in_tempdir(spec: RunSpec) -> dict[str, Any]:
    """
    The Ray task: one run in a temporary folder of the worker, deleted afterwards.

    :param spec: the run
    :return: its result, with the last lines of its log (``log_tail``) whatever the outcome, as its folder is gone
    """
    with tempfile.TemporaryDirectory(prefix="sb3-course-compare-") as folder:
        result = run_training(spec, Path(folder))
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

    def run(self, runs: Sequence[tuple[RunSpec, Path]]) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
        """
        :param runs: the runs (their local log folders are not used: the runs train on the workers)
        :return: ``(spec, result)`` in the order the runs finish
        """
        ray = self.ray
        started_here = not ray.is_initialized()
        if started_here:
            if self.address is None:
                ray.init(num_cpus=self.num_cpus, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=self.address, log_to_driver=False)
        task = ray.remote(num_cpus=1)(run_in_tempdir)
        specs = {task.remote(spec): spec for spec, _ in runs}
        pending = list(specs)
        try:
            while pending:
                (done,), pending = ray.wait(pending, num_returns=1)
                try:
                    result = ray.get(done)
                except ray.exceptions.RayError as error:
                    # the task itself died (worker lost, out of memory, ...): no result came back
                    result = failed(specs[done], f"Ray task failed: {type(error).__name__}: {error}")
                yield specs[done], result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started_here:
                ray.shutdown()
