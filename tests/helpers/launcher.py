"""The launcher in a subprocess (headless, single-threaded), its output for assertion messages, and ``chdir``."""

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

PYTHON_M = [sys.executable, "-m", "sb3_course"]


def headless_env(**extra: str) -> dict[str, str]:
    """The environment of a launcher subprocess: headless and single-threaded, whatever the developer's shell has."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **extra)
    return env


def run_module(
    *args: str, cwd: Path, env: dict[str, str] | None = None, command: list[str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess:
    """
    Run ``python -m sb3_course ARGS`` (or ``command ARGS``).

    :return: the finished process, stdout and stderr as text
    """
    return subprocess.run(
        [*(command or PYTHON_M), *args],
        cwd=cwd,
        env=headless_env() if env is None else env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def output(proc: subprocess.CompletedProcess, tail: int | None = None) -> str:
    """The stdout and stderr of a process (their last ``tail`` characters), for an assertion message."""
    stdout, stderr = (proc.stdout, proc.stderr) if tail is None else (proc.stdout[-tail:], proc.stderr[-tail:])
    return f"--- stdout\n{stdout}\n--- stderr\n{stderr}"


@contextlib.contextmanager
def chdir(folder: Path) -> Iterator[None]:
    """Work in ``folder`` for the block, in-process (``contextlib.chdir`` is Python 3.11's; we support 3.10)."""
    previous = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(previous)


def sigint_by_default() -> None:
    """
    A ``preexec_fn``: in the child, before Python starts, SIGINT back to its default, so that a Ctrl-C (SIGINT) sent
    to it raises KeyboardInterrupt even when the test run inherited SIGINT ignored (started by ``make test &``).
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
