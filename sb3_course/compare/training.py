"""
Train the runs of a comparison (``sb3-course compare``): those without a result in its folder on an executor, with
the progress on stderr; the finished ones reused.
"""

import contextlib
import shlex
import sys
from pathlib import Path
from typing import Any

from sb3_course.compare import runs as run_lib
from sb3_course.compare.executors import Executor
from sb3_course.compare.progress import RunsProgress, StepProgress


def _print_tail(message: str, tail: list[str]) -> None:
    from tqdm import tqdm

    tqdm.write("\n    ".join([message, *tail]), file=sys.stderr)


def train_all(
    specs: list[run_lib.RunSpec], out: Path, executor: Executor, ships_results: bool
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """
    Train the runs that have no result in ``out`` yet, reuse the others.

    :param specs: the runs
    :param out: the comparison's folder
    :param executor: where to train
    :param ships_results: whether the runs train elsewhere (Ray): then their log's last lines are written locally
    :return: the successful runs' results (in the order of ``specs``) and the failed runs'
    """
    done: dict[run_lib.RunSpec, dict[str, Any]] = {}
    pending = []
    for spec in specs:
        folder = spec.folder(out)
        result = run_lib.read_result(folder)
        if result is not None and result.get("train_args") == spec.train_args():
            done[spec] = result
            continue
        if result is not None:
            print(f"{folder}: trained with other arguments ({shlex.join(result.get('train_args', []))}), rerunning")
        elif folder.exists():
            _print_tail(
                f"{folder}: no result (crashed or killed), rerunning; its log ended with:",
                run_lib.log_tail(folder / run_lib.LOG_FILE),
            )
        run_lib.clear_run(folder)
        pending.append((spec, folder))
    if done:
        print(f"Reusing {len(done)} finished runs in {out / 'runs'}")
    failures = []
    warned = False
    progress = RunsProgress(len(pending))
    # per-run steps only where the runs' folders are here (Ray runs train in folders on the workers)
    steps = contextlib.nullcontext() if ships_results else StepProgress(pending)
    with contextlib.closing(progress), steps as step_progress:
        for spec, result in executor.run(pending, on_start=progress.started):
            if result.get("priority_warning") and not warned:
                # the same cause for every run: said once, each run's result keeps it
                _print_tail(f"warning: {result['priority_warning']}", [])
                warned = True
            if step_progress is not None:
                step_progress.finished(spec, result)
            folder = spec.folder(out)
            if ships_results:
                folder.mkdir(parents=True, exist_ok=True)
                host = result.get("host", "a Ray worker")
                lines = [f"# the last lines of the log of a run on {host}", *result.get("log_tail", [])]
                (folder / run_lib.LOG_FILE).write_text("\n".join(lines) + "\n")
            if "error" in result:
                failures.append(result)
                _print_tail(
                    f"FAILED {spec.algo} on {spec.env}, seed {spec.seed}: {result['error']}", result.get("log_tail", [])
                )
            else:
                result.pop("log_tail", None)
                run_lib.write_result(folder, result)
                done[spec] = result
            progress.finished(spec)
    return [done[spec] for spec in specs if spec in done], failures
