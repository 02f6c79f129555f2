"""
The zoo's own logging options work on a fresh install: ``-tb DIR`` (tensorboard) and ``--progress`` (tqdm + rich)
through the real launcher, and pyproject.toml declares what they need.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
TRAIN_TINY = ["train", "--algo", "reinforce", "--env", "CartPole-v1", "-n", "600", "--eval-freq", "300"]
TRAIN_TINY += ["--eval-episodes", "2", "--num-threads", "1", "--verbose", "0", "-f", "logs"]


def _train(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    command = [sys.executable, "-m", "sb3_course", *TRAIN_TINY, *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=120, check=False)


def test_dependencies_declared() -> None:
    tomllib = pytest.importorskip("tomllib" if sys.version_info >= (3, 11) else "tomli")
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    names = {re.split(r"[<>=~!\[; ]", requirement)[0] for requirement in project["dependencies"]}
    assert {"tensorboard", "tqdm", "rich"} <= names
    assert any(requirement.startswith("ray") for requirement in project["optional-dependencies"]["ray"])


def test_tensorboard_log(tmp_path: Path) -> None:
    proc = _train("-tb", "tb", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (events,) = (tmp_path / "tb" / "CartPole-v1").glob("REINFORCE_1/events.out.tfevents.*")
    assert events.stat().st_size > 0


def test_progress_bar(tmp_path: Path) -> None:
    proc = _train("--progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    # rich's bar: "100% ━━━━ 664/600 [ 0:00:00 < 0:00:00 , 2,177 it/s ]"
    assert re.search(r"100% .*\d+/600", proc.stdout + proc.stderr), proc.stdout
