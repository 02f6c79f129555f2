"""
One run of ``sb3-course compare``: the ``sb3-course train`` command of one (algo, env, seed), its own log folder, and
its results collected as plain data (a JSON-serialisable dict), so that any executor can ship them back.

A run's result holds the zoo's evaluations (``evaluations.npz``: timesteps and per-episode returns), the training
episodes of its ``*.monitor.csv`` files, the wall-clock time and fps, the exit code, and the last lines of its log
when it failed. ``result.json`` is written (atomically) only at the end of a successful run: a folder without one is
a run that crashed or was killed. A run that trained but finished no training episode (a budget shorter than an
episode of each env) is a successful run with ``training_episodes`` 0: its evaluations count.

The training subprocess runs at the nice value it is given (that of the user who started ``compare``), not at the one
it would inherit from a Ray worker, which Ray starts at a lower priority.
"""

import contextlib
import datetime
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_course.common.interrupt import atomic_path
from sb3_course.common.safe_files import read_zoo_yaml
from sb3_course.compare.readers import finite_or_none, read_evaluations, read_monitor

RESULT_FILE = "result.json"
LOG_FILE = "train.log"
LOG_TAIL_LINES = 30


@dataclass(frozen=True)
class RunSpec:
    """
    One training run: what ``sb3-course train`` is given, apart from its log folder.

    :param algo: zoo name of the algorithm (``reinforce``, ``a2c``, ...)
    :param env: environment id
    :param seed: the run's ``--seed``
    :param n_timesteps: ``-n`` (None: the ``n_timesteps`` of the algorithm's shipped hyperparameters)
    :param eval_freq: ``--eval-freq``, in environment steps
    :param eval_episodes: ``--eval-episodes``
    :param extra_args: further ``sb3-course train`` arguments, the same for every run (``-params ...``)
    """

    algo: str
    env: str
    seed: int
    n_timesteps: int | None
    eval_freq: int
    eval_episodes: int
    extra_args: tuple[str, ...] = ()

    def train_args(self) -> list[str]:
        """:return: the ``sb3-course train`` arguments of the run, without its log folder (``-f``)"""
        budget = [] if self.n_timesteps is None else ["-n", str(self.n_timesteps)]
        args = ["--algo", self.algo, "--env", self.env, "--seed", str(self.seed), *budget]
        args += ["--eval-freq", str(self.eval_freq), "--eval-episodes", str(self.eval_episodes), "--num-threads", "1"]
        return [*args, *self.extra_args]

    def folder(self, out: Path) -> Path:
        """
        :param out: the ``--out`` folder of the comparison
        :return: the run's own log folder (two zoo runs in one ``-f`` folder would overwrite each other's evaluations)
        """
        return Path(out) / "runs" / self.algo / self.env.replace("/", "-") / f"seed_{self.seed}"


def train_command(spec: RunSpec, folder: Path) -> list[str]:
    """
    :param spec: the run
    :param folder: its log folder
    :return: the command line, ``python -m sb3_course train ... -f FOLDER``
    """
    return [sys.executable, "-m", "sb3_course", "train", *spec.train_args(), "-f", str(folder)]


def log_tail(path: Path, n_lines: int = LOG_TAIL_LINES) -> list[str]:
    """:return: the last ``n_lines`` lines of the text file ``path`` (none if it does not exist)"""
    if not path.is_file():
        return []
    return path.read_text(errors="replace").splitlines()[-n_lines:]


def current_niceness() -> int | None:
    """:return: the nice value of the calling thread (what a subprocess it starts inherits), None where the OS has none"""
    return os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else None


def _niceness_setter(niceness: int) -> Callable[[], None]:
    """:return: the ``preexec_fn`` that sets the child's nice value, in the child before it runs the command"""

    def set_niceness() -> None:
        # lowering a nice value needs privileges: on EPERM the child keeps the inherited one, which the parent reads
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, niceness)

    return set_niceness


def run_subprocess(command: list[str], log: Any, env: dict[str, str], niceness: int | None = None) -> tuple[int, int | None]:
    """
    Run ``command`` to its end at the nice value ``niceness``.

    :param command: the command line
    :param log: the open file that gets its stdout and stderr
    :param env: its environment
    :param niceness: its nice value (None: this thread's, inherited)
    :return: its exit code and the nice value it ran at (None where the OS has none)
    """
    # only a different value needs a preexec_fn (which is not thread-safe: the local executor's threads never need it)
    setter = None if niceness is None or niceness == current_niceness() else _niceness_setter(niceness)
    with subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, preexec_fn=setter) as process:
        try:
            ran_at = None
            with contextlib.suppress(OSError):
                # the child has run the preexec_fn: Popen returns once it started the command
                ran_at = os.getpriority(os.PRIO_PROCESS, process.pid) if hasattr(os, "getpriority") else None
            return process.wait(), ran_at
        except BaseException:
            process.kill()
            raise


def run_training(spec: RunSpec, folder: Path, niceness: int | None = None) -> dict[str, Any]:
    """
    Train one run in a subprocess (one thread), its output in ``FOLDER/train.log``, and collect its results.

    :param spec: the run
    :param folder: its log folder, created if needed (it should hold no earlier zoo run of the same algo and env)
    :param niceness: the nice value to train at (None: this thread's)
    :return: the result (see :func:`collect_zoo_run`), with ``returncode``, ``wall_s``, ``fps``, ``train_args``,
        ``niceness`` (the one the training ran at), ``priority_warning`` when it could not be ``niceness``, and
        ``error`` + ``log_tail`` when the run failed
    """
    folder.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    start = time.perf_counter()
    with open(folder / LOG_FILE, "w") as log:
        returncode, ran_at = run_subprocess(train_command(spec, folder), log, env, niceness)
    wall_s = time.perf_counter() - start
    result: dict[str, Any] = {"algo": spec.algo, "env": spec.env, "seed": spec.seed, "niceness": ran_at}
    if niceness is not None and ran_at is not None and ran_at != niceness:
        result["priority_warning"] = (
            f"the training ran at nice value {ran_at}, not at compare's {niceness}: lowering a nice value needs "
            "privileges (CAP_SYS_NICE, or a nice limit `ulimit -e` that allows it)"
        )
    evaluations = sorted((folder / spec.algo).glob("*/evaluations.npz"))
    if returncode == 0 and len(evaluations) == 1:
        try:
            result.update(collect_zoo_run(evaluations[0].parent))
        except ValueError as error:
            result["error"] = str(error)
    elif returncode == 0:
        found = "none" if not evaluations else f"{len(evaluations)}"
        result["error"] = f"expected one evaluations.npz under {folder / spec.algo}, found {found} (is --eval-freq > -n?)"
    else:
        result["error"] = f"sb3-course train exited with code {returncode}"
    n_timesteps = result.get("n_timesteps")
    result.update(
        train_args=spec.train_args(),
        returncode=returncode,
        wall_s=wall_s,
        fps=None if not n_timesteps else n_timesteps / wall_s,
        host=socket.gethostname(),
        finished_at=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    )
    if "error" in result:
        result["log_tail"] = log_tail(folder / LOG_FILE)
    return result


def failed(spec: RunSpec, error: str) -> dict[str, Any]:
    """:return: the result of a run that could not even start or report (e.g. its Ray worker died)"""
    return {"algo": spec.algo, "env": spec.env, "seed": spec.seed, "train_args": spec.train_args(), "error": error}


def collect_zoo_run(save_path: Path) -> dict[str, Any]:
    """
    Collect what one zoo run wrote in its folder ``<log folder>/<algo>/<env>_<k>``.

    :param save_path: the zoo run's folder (holding ``evaluations.npz``, ``*.monitor.csv``, ``<env>/args.yml``)
    :return: ``algo``, ``env``, ``seed``, ``n_timesteps``, ``eval_freq``, ``eval_episodes`` (from the zoo's ``args.yml``
        and ``config.yml``), ``evaluations``
        (``timesteps``, ``results``: one list of episode returns per evaluation, ``ep_lengths``), ``monitor``
        (the training episodes' ``returns``, ``lengths`` and ``t``, seconds since the start, and how many ``envs``
        and ``envs_without_episode``; see :func:`~sb3_course.compare.readers.read_monitor`; only if the zoo wrote
        monitor files), all as plain lists, ``training_episodes`` (None without monitor files), and ``error`` when
        the file holds no evaluation
    :raises ValueError: naming the file, when ``evaluations.npz`` is not one of the zoo's
    """
    (args_file,) = save_path.glob("*/args.yml")
    args = read_zoo_yaml(args_file)
    config_file = args_file.parent / "config.yml"
    config = read_zoo_yaml(config_file) if config_file.is_file() else {}
    n_timesteps = args.get("n_timesteps", -1)
    if n_timesteps is None or n_timesteps <= 0:
        n_timesteps = config.get("n_timesteps")
    evaluations = read_evaluations(save_path / "evaluations.npz")
    result: dict[str, Any] = {
        "algo": args["algo"],
        "env": args["env"],
        "seed": args["seed"],
        "n_timesteps": None if n_timesteps is None else int(float(n_timesteps)),
        "eval_freq": args.get("eval_freq"),
        "eval_episodes": args.get("eval_episodes"),
        "evaluations": evaluations,
    }
    monitor = read_monitor(save_path)
    result["training_episodes"] = None if monitor is None else len(monitor["returns"])
    if monitor is not None:
        result["monitor"] = monitor
    if not evaluations["timesteps"]:
        result["error"] = f"{save_path / 'evaluations.npz'} holds no evaluation"
    return result


def write_result(folder: Path, result: dict[str, Any]) -> None:
    """
    Write ``FOLDER/result.json`` atomically (a temporary file, then a rename): it exists only when complete. Strict
    JSON: a non-finite number (a NaN or infinite return) is written as null.
    """
    with atomic_path(folder / RESULT_FILE) as temporary:
        temporary.write_text(json.dumps(finite_or_none(result), indent=1, allow_nan=False))


def read_result(folder: Path) -> dict[str, Any] | None:
    """:return: the result of a finished run in ``folder``, None if it has none"""
    path = folder / RESULT_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def clear_run(folder: Path) -> None:
    """Remove what an unfinished run left in ``folder``, so that its rerun is the zoo's first run there again."""
    if folder.exists():
        shutil.rmtree(folder)


def from_logs(folders: Sequence[Path]) -> list[dict[str, Any]]:
    """
    Results of existing zoo runs, without training: every ``evaluations.npz`` under ``folders`` (e.g. a zoo ``-f``
    folder, ``<folder>/<algo>/<env>_<k>/evaluations.npz``, or the ``runs/`` of an earlier comparison), and the
    ``result.json`` of earlier comparisons' runs that trained on Ray workers. When the same (algo, env, seed) was run
    several times, the latest zoo run is kept.

    :param folders: log folders
    :return: one result per run; the wall-clock time is the monitor's (the last training episode's end); a run whose
        ``evaluations.npz`` holds no evaluation or cannot be read has an ``error``
    """
    latest: dict[tuple[str, str, int], tuple[float, dict[str, Any]]] = {}
    for folder in folders:
        for evaluations in sorted(Path(folder).rglob("evaluations.npz")):
            if not any(evaluations.parent.glob("*/args.yml")):
                continue
            try:
                result = collect_zoo_run(evaluations.parent)
            except ValueError as error:
                # the run is known by its args.yml only: report it as failed, with the others
                (args_file,) = evaluations.parent.glob("*/args.yml")
                args = read_zoo_yaml(args_file)
                result = {"algo": args["algo"], "env": args["env"], "seed": args["seed"], "error": str(error)}
            monitor = result.get("monitor")
            wall_s = monitor["t"][-1] if monitor and monitor["t"] else None
            n_timesteps = result.get("n_timesteps")
            result.update(returncode=0, wall_s=wall_s, fps=n_timesteps / wall_s if wall_s and n_timesteps else None)
            result["log_folder"] = str(evaluations.parent)
            key = (result["algo"], result["env"], result["seed"])
            mtime = evaluations.stat().st_mtime
            if key not in latest or mtime >= latest[key][0]:
                latest[key] = (mtime, result)
    # the runs of an earlier comparison whose zoo folder stayed on a Ray worker: their result.json
    for folder in folders:
        for path in sorted(Path(folder).rglob(RESULT_FILE)):
            result = json.loads(path.read_text())
            latest.setdefault((result["algo"], result["env"], result["seed"]), (path.stat().st_mtime, result))
    return [result for _, result in latest.values()]
