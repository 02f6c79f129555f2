"""
The release installs: ``python -m build`` makes an sdist and, from it, a wheel that ``twine check`` accepts, with the
package data inside (the zoo hyperparameter files, ``py.typed``, compare's shipped random-policy references); the wheel
installed into a fresh virtual environment runs the launcher and a README example from there.

The fresh environment gets no dependency from the network (torch and the zoo are large): it sees this environment's
site-packages through a ``.pth`` path line, which adds the folder but runs none of its ``.pth`` files, so the editable
install of the repository (its ``__editable__`` finder) stays out and ``sb3_course`` is the wheel's copy.
"""

import importlib.metadata
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest
from test_readme import readme_python

import sb3_course.version

REPO = Path(__file__).resolve().parents[1]
# what the wheel must ship besides the modules
DATA = [
    *(f"sb3_course/hyperparams/{path.name}" for path in sorted((REPO / "hyperparams").glob("*.yml"))),
    "sb3_course/py.typed",
    "sb3_course/compare/random_scores.json",
    # the stored reference comparisons, for compare --check NAME (through the link sb3_course/compare/references)
    *(f"sb3_course/compare/references/{path.name}" for path in sorted((REPO / "benchmarks" / "reference").glob("*.json"))),
]


def test_one_version() -> None:
    """The installed metadata's version is the package's: ``pyproject.toml`` reads it from ``sb3_course/version.py``."""
    assert importlib.metadata.version("sb3-course") == sb3_course.version.__version__
    assert 'dynamic = ["version"]' in (REPO / "pyproject.toml").read_text()


def _run(*command: str | Path, cwd: Path, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    """Run ``command``; it must succeed. :return: its output, stdout and stderr together"""
    result = subprocess.run(
        [str(part) for part in command],
        cwd=cwd,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        timeout=timeout,
    )
    assert result.returncode == 0, f"{' '.join(map(str, command))}: exit {result.returncode}\n{result.stdout[-4000:]}"
    return result.stdout


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """
    ``python -m build`` of the repository: the sdist, then the wheel built from the unpacked sdist (so what the sdist
    lacks, the wheel lacks too). Without build isolation: the test environment's setuptools, no network.
    """
    # from a copy without the build leftovers: setuptools adds the files an old *.egg-info/SOURCES.txt lists, which
    # would hide package data that the configuration no longer ships
    source = tmp_path_factory.mktemp("source") / "sb3-course"
    leftovers = shutil.ignore_patterns(
        ".git", ".venv", "*.egg-info", "build", "_build", "dist", "logs", "__pycache__", ".*_cache"
    )
    shutil.copytree(REPO, source, symlinks=True, ignore=leftovers)
    out = tmp_path_factory.mktemp("dist")
    _run(sys.executable, "-m", "build", "--no-isolation", "--outdir", out, source, cwd=out)
    return out


def _wheel(dist: Path) -> Path:
    (wheel,) = dist.glob("sb3_course-*.whl")
    return wheel


def test_twine_accepts_the_release(dist: Path) -> None:
    """``twine check --strict``: the metadata and the README as long description render on PyPI."""
    files = sorted(dist.iterdir())
    assert sorted(path.suffix for path in files) == [".gz", ".whl"]
    output = _run(sys.executable, "-m", "twine", "check", "--strict", *files, cwd=dist)
    assert output.count("PASSED") == 2, output


def test_the_release_ships_its_data(dist: Path) -> None:
    """The wheel and the sdist hold the data files (the hyperparameters through the link sb3_course/hyperparams)."""
    version = sb3_course.version.__version__
    wheel = zipfile.ZipFile(_wheel(dist)).namelist()
    assert set(DATA) <= set(wheel), sorted(set(DATA) - set(wheel))
    assert f"sb3_course-{version}.dist-info/licenses/LICENSE" in wheel
    assert not [name for name in wheel if name.startswith(("tests/", "benchmarks/", "docs/"))]
    metadata = zipfile.ZipFile(_wheel(dist)).read(f"sb3_course-{version}.dist-info/METADATA").decode()
    assert f"Version: {version}" in metadata and "License-Expression: MIT" in metadata
    assert "Description-Content-Type: text/markdown" in metadata and "# sb3-course" in metadata
    (sdist,) = dist.glob("sb3_course-*.tar.gz")
    with tarfile.open(sdist) as archive:
        members = {member.name.split("/", 1)[1]: member for member in archive.getmembers() if "/" in member.name}
    assert {*DATA, "LICENSE", "README.md", "pyproject.toml"} <= set(members)
    assert not [name for name in members if name.startswith(("tests/", "benchmarks/", "docs/"))]
    assert all(members[name].isfile() for name in DATA)  # files, not a link that would point out of the package


@pytest.fixture(scope="module")
def venv(dist: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """
    A fresh virtual environment with the wheel installed (``pip install --no-deps``) and this environment's
    site-packages visible for the dependencies, the repository's editable install excluded.
    """
    root = tmp_path_factory.mktemp("venv")
    venv = root / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=root)
    python = venv / "bin" / "python"
    # this environment's pip, run for the new interpreter: installed before the .pth exists, nothing is "already there"
    _run(sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", _wheel(dist), cwd=root)
    site = _run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=root).strip()
    # this interpreter's site-packages folders, as path lines: they join sys.path after the new venv's own, and none
    # of their .pth files (the editable install's finder among them) is run
    ours = [path for path in sys.path if Path(path).name in ("site-packages", "dist-packages") and Path(path).is_dir()]
    Path(site, "repo_dependencies.pth").write_text("".join(f"{path}\n" for path in ours))
    return venv


def _environ(venv: Path) -> dict[str, str]:
    """The new venv first on PATH, no PYTHONPATH (nothing of the repository), headless, one thread."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DISPLAY", "WAYLAND_DISPLAY")}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return env


def test_the_wheel_is_what_the_new_venv_imports(venv: Path, tmp_path: Path) -> None:
    """``sb3_course`` in the new venv is the wheel's copy, of the same version; the editable finder is not there."""
    script = (
        "import importlib.metadata, sys, sb3_course, sb3_course.version; "
        "print(sb3_course.__file__); print(importlib.metadata.version('sb3-course'), sb3_course.version.__version__); "
        "print(any('editable' in type(finder).__name__.lower() or 'editable' in repr(finder) for finder in sys.meta_path))"
    )
    where, versions, editable = _run(venv / "bin" / "python", "-c", script, cwd=tmp_path, env=_environ(venv)).split("\n")[:3]
    assert Path(where).is_relative_to(venv) and not Path(where).is_relative_to(REPO), where
    assert versions == f"{sb3_course.version.__version__} {sb3_course.version.__version__}"
    assert editable == "False"


def test_the_installed_launcher_trains(venv: Path, tmp_path: Path) -> None:
    """From the new venv: ``sb3-course --help``, ``python -m sb3_course --help``, and a short zoo training run."""
    env = _environ(venv)
    assert "train" in _run(venv / "bin" / "sb3-course", "--help", cwd=tmp_path, env=env)
    assert "train" in _run(venv / "bin" / "python", "-m", "sb3_course", "--help", cwd=tmp_path, env=env)
    logs = tmp_path / "logs"
    _run(venv / "bin" / "sb3-course", "train", "--algo", "reinforce", "--env", "CartPole-v1", "-n", "2000", "-f", logs,
         cwd=tmp_path, env=env)  # fmt: skip
    run = logs / "reinforce" / "CartPole-v1_1"
    assert (run / "CartPole-v1.zip").is_file()
    # the zoo read the wheel's hyperparameter file
    args = (run / "CartPole-v1" / "args.yml").read_text()
    assert str(venv) in args and "hyperparams/reinforce.yml" in args and str(REPO) not in args


def test_a_readme_example_runs_from_the_new_venv(venv: Path, tmp_path: Path) -> None:
    """The README's first Python example (REINFORCE on CartPole-v1, its budget shrunk) with the installed package."""
    example = tmp_path / "example.py"
    example.write_text(readme_python("from sb3_course import REINFORCE") + "\nprint(action)\n")
    output = _run(venv / "bin" / "python", example, cwd=tmp_path, env=_environ(venv))
    assert output.strip().splitlines()[-1] in ("0", "1")
    assert (tmp_path / "reinforce_cartpole.zip").is_file()
