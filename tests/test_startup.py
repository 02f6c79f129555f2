"""
The launcher's start-up: ``sb3-course --help``, the ``--help`` of the commands we add and a mistyped command import
neither torch nor the zoo nor Stable-Baselines3 (seconds before a usage line otherwise), through the real entry points
in subprocesses, read from ``python -X importtime``; and the lazy package face (PEP 562) that makes it possible.
"""

import subprocess
import sys
from pathlib import Path

import pytest
from helpers.launcher import headless_env, output

import sb3_course

SCRIPT = Path(sys.executable).parent / "sb3-course"
# the packages a help must not import (torch through SB3 and the zoo)
HEAVY = ("torch", "rl_zoo3", "stable_baselines3", "sb3_contrib")
# the commands' arguments, and their exit status
HELPS = [
    (["--help"], 0),
    ([], 2),  # no command: the help, exit status 2
    (["compare", "--help"], 0),
    (["algorithms", "--help"], 0),
    (["algorithms"], 0),  # the listing itself: metadata and yml files (tests/test_plugins.py: with a plugin installed)
    (["collect", "--help"], 0),
    (["convert-buffer", "--help"], 0),
    (["evaluate-offline", "--help"], 0),
    (["plot-values", "--help"], 0),
    (["trian"], 2),  # an unknown command: one line
]


def imported_modules(importtime: str) -> set[str]:
    """:return: the modules named in the ``-X importtime`` report (on stderr) of a process"""
    return {
        line.rpartition("|")[2].strip() for line in importtime.splitlines() if line.startswith("import time:") and "|" in line
    }


def _run_importtime(command: list[str], tmp_path: Path) -> tuple[subprocess.CompletedProcess, set[str]]:
    """:return: the finished ``command`` (run with import times reported) and the modules it imported"""
    proc = subprocess.run(
        command, cwd=tmp_path, env=headless_env(PYTHONPROFILEIMPORTTIME="1"), capture_output=True, text=True, timeout=60
    )
    return proc, imported_modules(proc.stderr)


def _heavy(modules: set[str]) -> list[str]:
    return sorted(name for name in modules if name.split(".")[0] in HEAVY)


@pytest.mark.parametrize(("args", "status"), HELPS, ids=[" ".join(args) or "no command" for args, _ in HELPS])
def test_help_imports_no_torch_nor_zoo(tmp_path: Path, args: list[str], status: int) -> None:
    command = [str(SCRIPT)] if SCRIPT.is_file() else [sys.executable, "-m", "sb3_course"]
    proc, modules = _run_importtime([*command, *args], tmp_path)
    assert proc.returncode == status, output(proc)
    assert "sb3_course.launcher" in modules  # (the report is read)
    assert not _heavy(modules), f"sb3-course {' '.join(args)} imports {_heavy(modules)}"
    if args[-1:] == ["--help"] or not args:
        assert proc.stdout.startswith(f"usage: sb3-course {' '.join(args[:-1])}".rstrip()), output(proc)
    elif args == ["algorithms"]:
        assert proc.stdout.startswith("algorithm ") and "reinforce " in proc.stdout, output(proc)
    else:
        assert "sb3-course: error: unknown command 'trian'" in proc.stderr, output(proc)


def test_python_m_help_imports_no_torch_nor_zoo(tmp_path: Path) -> None:
    proc, modules = _run_importtime([sys.executable, "-m", "sb3_course", "--help"], tmp_path)
    assert proc.returncode == 0, output(proc)
    assert proc.stdout.startswith("usage: sb3-course"), output(proc)
    assert "sb3_course.launcher" in modules and not _heavy(modules), _heavy(modules)


def test_zoo_command_imports_the_zoo(tmp_path: Path) -> None:
    """The check reads what is imported: a zoo command's help does import the zoo (and so torch)."""
    proc, modules = _run_importtime([sys.executable, "-m", "sb3_course", "plot-train", "--help"], tmp_path)
    assert proc.returncode == 0, output(proc)
    assert {"rl_zoo3", "torch"} <= modules


def test_package_face_is_lazy(tmp_path: Path) -> None:
    code = "import sys, sb3_course; print(sorted({m.split('.')[0] for m in sys.modules}))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=headless_env(), capture_output=True, text=True)
    assert proc.returncode == 0, output(proc)
    assert not set(eval(proc.stdout)) & set(HEAVY), proc.stdout
    # ... and still gives every name of __all__, by attribute, by `from sb3_course import`, in dir()
    assert set(sb3_course.__all__) <= set(dir(sb3_course))
    from sb3_course import FQI, ExpectedSARSA, safe_load
    from sb3_course.common.safe_load import safe_load as safe_load_itself
    from sb3_course.fqi.fqi import FQI as FQI_ITSELF
    from sb3_course.tabular.expected_sarsa import ExpectedSARSA as EXPECTED_SARSA_ITSELF

    assert (FQI, ExpectedSARSA, safe_load) == (FQI_ITSELF, EXPECTED_SARSA_ITSELF, safe_load_itself)
    for name in sb3_course.__all__:
        assert getattr(sb3_course, name) is not None
    assert "GridWorld-v0" in __import__("gymnasium").registry  # the eager import of sb3_course.envs
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        sb3_course.nope  # noqa: B018
