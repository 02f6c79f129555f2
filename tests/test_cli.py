"""
Tests of the ``sb3-course`` launcher: the real entry points (``sb3-course`` script, ``python -m sb3_course``)
in subprocesses with tiny budgets, plus in-process checks of the zoo registration.
"""

import csv
import importlib.util
import inspect
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).parent / "sb3-course"
PYTHON_M = [sys.executable, "-m", "sb3_course"]
HYPERPARAMS_FILE = REPO_ROOT / "hyperparams" / "reinforce.yml"
# Keys of a zoo hyperparameter entry that the zoo consumes itself (not passed to the algorithm's constructor)
ZOO_KEYS = {"n_timesteps", "n_envs", "policy", "normalize", "env_wrapper", "vec_env_wrapper", "frame_stack", "callback"}
TRAIN_TINY = ["--env", "CartPole-v1", "-n", "600", "--eval-freq", "300", "--eval-episodes", "2", "--num-threads", "1"]


def _env() -> dict[str, str]:
    # Headless and single-threaded, whatever the developer's shell has
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _command(via_module: bool) -> list[str]:
    if via_module:
        return list(PYTHON_M)
    if not SCRIPT.is_file():
        pytest.skip(f"console script not installed next to {sys.executable}")
    return [str(SCRIPT)]


def run_cli(*args: str, cwd: Path, via_module: bool = False, timeout: float = 120) -> subprocess.CompletedProcess:
    """
    Run ``sb3-course ARGS`` (or ``python -m sb3_course ARGS``).

    :return: the finished process, stdout and stderr as text
    """
    return subprocess.run(
        [*_command(via_module), *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout, check=False
    )


def _out(proc: subprocess.CompletedProcess) -> str:
    return f"--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"


def _loaded_conf(stdout: str) -> Path:
    lines = [line for line in stdout.splitlines() if line.startswith("Loading hyperparameters from:")]
    assert len(lines) == 1, stdout
    return Path(lines[0].split(":", 1)[1].strip())


def _train_two_runs(root: Path) -> list[str]:
    """
    Two tiny REINFORCE runs (seeds 0 and 1, in parallel) into ``root/logs``.

    :return: the stdout of each run
    """
    procs = []
    for seed in (0, 1):
        # Separate log folders while running (the zoo picks the run id when it starts), merged afterwards
        cmd = [*_command(False), "train", "--algo", "reinforce", *TRAIN_TINY, "--seed", str(seed), "-f", f"logs{seed}"]
        procs.append(subprocess.Popen(cmd, cwd=root, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    stdouts = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, _out(subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr))
        stdouts.append(stdout)
    logs = root / "logs" / "reinforce"
    logs.mkdir(parents=True)
    for seed in (0, 1):
        shutil.move(root / f"logs{seed}" / "reinforce" / "CartPole-v1_1", logs / f"CartPole-v1_{seed + 1}")
    return stdouts


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """
    Log folder with two tiny REINFORCE runs on CartPole-v1, trained once per session, shared by the xdist workers.

    :return: the folder containing ``logs/`` and the stdout of each training run
    """
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = tmp_path_factory.mktemp("reinforce_runs")
        return root, _train_two_runs(root)
    from filelock import FileLock

    # The parent of the workers' base temp folders is this session's
    root = tmp_path_factory.getbasetemp().parent / "reinforce_runs"
    with FileLock(f"{root}.lock"):
        if not (root / "done").is_file():
            shutil.rmtree(root, ignore_errors=True)
            root.mkdir()
            for seed, stdout in enumerate(_train_two_runs(root)):
                (root / f"stdout{seed}.txt").write_text(stdout)
            (root / "done").touch()
    return root, [(root / f"stdout{seed}.txt").read_text() for seed in (0, 1)]


def test_help_lists_commands(tmp_path: Path) -> None:
    from sb3_course.cli import COMMANDS

    proc = run_cli("--help", cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
    for name in ("train", "enjoy", "record-video", "plot-train", "all-plots", "plot-from-file"):
        assert name in COMMANDS
        assert f"    {name}" in proc.stdout
    assert "reinforce" in proc.stdout


def test_unknown_command(tmp_path: Path) -> None:
    proc = run_cli("trian", "--algo", "reinforce", cwd=tmp_path, via_module=True)
    assert proc.returncode == 2, _out(proc)
    assert "unknown command 'trian'" in proc.stderr
    assert "train, enjoy, record-video, plot-train, all-plots, plot-from-file" in proc.stderr


def test_unknown_algo_lists_ours_and_stock(tmp_path: Path) -> None:
    proc = run_cli("train", "--algo", "nosuchalgo", "--env", "CartPole-v1", cwd=tmp_path, via_module=True)
    assert proc.returncode == 2, _out(proc)
    assert "sb3-course train: error: argument --algo: invalid choice: 'nosuchalgo'" in proc.stderr
    assert "'reinforce'" in proc.stderr
    assert "'dqn'" in proc.stderr
    assert not (tmp_path / "logs").exists()


def test_train_reinforce_uses_our_hyperparams(trained: tuple[Path, list[str]]) -> None:
    from sb3_course.zoo import default_conf_file

    root, stdouts = trained
    conf = default_conf_file("reinforce")
    for stdout in stdouts:
        assert _loaded_conf(stdout) == conf
    run = root / "logs" / "reinforce" / "CartPole-v1_1"
    assert (run / "CartPole-v1.zip").is_file()
    assert (run / "evaluations.npz").is_file()
    with open(run / "CartPole-v1" / "config.yml") as f:
        config = yaml.load(f, Loader=yaml.UnsafeLoader)
    # The saved hyperparameters are exactly our CartPole-v1 entry
    assert dict(config) == yaml.safe_load(conf.read_text())["CartPole-v1"]
    with open(run / "CartPole-v1" / "args.yml") as f:
        args = yaml.load(f, Loader=yaml.UnsafeLoader)
    assert args["algo"] == "reinforce"
    assert Path(args["conf_file"]) == conf


def test_train_stock_algo_keeps_zoo_hyperparams(tmp_path: Path) -> None:
    proc = run_cli(
        "train", "--algo", "dqn", "--env", "CartPole-v1", "-n", "300", "--eval-freq", "-1", "--num-threads", "1",
        "--seed", "0", "-f", "logs", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    spec = importlib.util.find_spec("rl_zoo3")
    assert spec is not None and spec.origin is not None
    zoo_file = Path(spec.origin).parent / "hyperparams" / "dqn.yml"
    assert _loaded_conf(proc.stdout).resolve() == zoo_file.resolve()
    assert (tmp_path / "logs" / "dqn" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


def test_train_explicit_conf_file_wins(tmp_path: Path) -> None:
    conf = tmp_path / "mine.yml"
    entry = {"n_envs": 1, "n_timesteps": 100, "policy": "MlpPolicy", "n_episodes": 1, "baseline": "mean"}
    conf.write_text(yaml.safe_dump({"CartPole-v1": entry}))
    proc = run_cli(
        "train", "--algo=reinforce", "--env", "CartPole-v1", "--eval-freq", "-1", "--num-threads", "1", "--seed", "0",
        "-f", "logs", "-conf", str(conf), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert _loaded_conf(proc.stdout) == conf
    with open(tmp_path / "logs" / "reinforce" / "CartPole-v1_1" / "CartPole-v1" / "config.yml") as f:
        assert dict(yaml.load(f, Loader=yaml.UnsafeLoader)) == entry


def test_enjoy(trained: tuple[Path, list[str]]) -> None:
    root, _ = trained
    proc = run_cli(
        "enjoy", "--algo", "reinforce", "--env", "CartPole-v1", "-f", "logs", "--no-render", "-n", "300", "--exp-id", "1",
        cwd=root,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert f"Loading {Path('logs', 'reinforce', 'CartPole-v1_1', 'CartPole-v1.zip')}" in proc.stdout
    assert "Mean reward:" in proc.stdout


def test_record_video(trained: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, _ = trained
    videos = tmp_path / "videos"
    proc = run_cli(
        "record-video", "--algo", "reinforce", "--env", "CartPole-v1", "-f", "logs", "-n", "20", "--exp-id", "1",
        "-o", str(videos), cwd=root,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert len(list(videos.glob("*.mp4"))) == 1, _out(proc)


def test_optimize_then_train_from_trial(tmp_path: Path) -> None:
    study = ["--storage", "logs/study.log", "--study-name", "tiny"]
    proc = run_cli(
        "train", "--algo", "reinforce", "--env", "CartPole-v1", "-optimize", "--n-trials", "2", "-n", "600",
        "--n-evaluations", "1", "--n-jobs", "1", "--sampler", "random", "--pruner", "none", "--no-optim-plots",
        "--num-threads", "1", "--seed", "0", "-f", "logs", *study, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert "Number of finished trials:  2" in proc.stdout
    reports = list((tmp_path / "logs" / "reinforce").glob("report_CartPole-v1_2-trials-600-random-none_*.csv"))
    assert len(reports) == 1, _out(proc)
    with open(reports[0]) as f:
        rows = list(csv.DictReader(f))
    assert [row["state"] for row in rows] == ["COMPLETE", "COMPLETE"]
    assert all(row["params_baseline"] in ("none", "mean", "value") for row in rows)
    # Train with a stored trial's hyperparameters: the zoo converts them back with our converter
    # (trial 1: the zoo ignores `--trial-id 0`, it tests `if self.trial_id`)
    proc = run_cli(
        "train", "--algo", "reinforce", "--env", "CartPole-v1", "-n", "200", "--eval-freq", "-1", "--num-threads", "1",
        "--seed", "0", "-f", "logs", *study, "--trial-id", "1", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert "Loading from Optuna study..." in proc.stdout
    # (the optimization run took CartPole-v1_1: the zoo creates a run folder even when optimizing)
    (log_path,) = [line.split(":", 1)[1].strip() for line in proc.stdout.splitlines() if line.startswith("Log path:")]
    with open(tmp_path / log_path / "CartPole-v1" / "config.yml") as f:
        config = yaml.load(f, Loader=yaml.UnsafeLoader)
    assert config["baseline"] == rows[1]["params_baseline"]
    assert config["gamma"] == pytest.approx(float(rows[1]["user_attrs_gamma"]))
    assert config["n_episodes"] == int(rows[1]["params_n_episodes"])


def test_plot_train_headless(trained: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, _ = trained
    figure = tmp_path / "curve.png"
    proc = run_cli(
        "plot-train", "--algo", "reinforce", "--env", "CartPole-v1", "-f", "logs", "-w", "5", "-o", str(figure), cwd=root
    )
    assert proc.returncode == 0, _out(proc)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"Saved figure to {figure}" in proc.stdout


def test_all_plots_then_plot_from_file(trained: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, _ = trained
    results = tmp_path / "results"
    proc = run_cli(
        "all-plots", "-a", "reinforce", "-e", "CartPole-v1", "-f", "logs", "-o", str(results), "--no-display", cwd=root
    )
    assert proc.returncode == 0, _out(proc)
    assert "|CartPole-v1 |" in proc.stdout
    assert results.with_suffix(".pkl").is_file()
    # plot_from_file needs at least 2 runs per algo/env (the zoo skips single runs, then fails)
    figure = tmp_path / "results_plot"
    proc = run_cli("plot-from-file", "-i", str(results), "-o", str(figure), "--format", "png", "-r", cwd=root)
    assert proc.returncode == 0, _out(proc)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_from_file_help_imports_rliable(tmp_path: Path) -> None:
    proc = run_cli("plot-from-file", "--help", cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
    assert "--rliable" in proc.stdout
    # plot_from_file silently ignores a failed rliable import: check it imports (arch vs pandas 3)
    import rliable.library  # noqa: F401


def test_register_with_zoo() -> None:
    import rl_zoo3.enjoy
    import rl_zoo3.exp_manager
    import rl_zoo3.train
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS
    from stable_baselines3 import DQN

    from sb3_course.reinforce import REINFORCE
    from sb3_course.zoo import OUR_ALGOS, convert_reinforce_params, register_with_zoo, sample_reinforce_params

    register_with_zoo()
    n_algos, n_samplers = len(ALGOS), len(HYPERPARAMS_SAMPLER)
    register_with_zoo()
    assert (len(ALGOS), len(HYPERPARAMS_SAMPLER)) == (n_algos, n_samplers)
    assert set(OUR_ALGOS) <= set(ALGOS)
    assert ALGOS["reinforce"] is REINFORCE
    assert ALGOS["dqn"] is DQN
    assert rl_zoo3.train.ALGOS is ALGOS
    assert rl_zoo3.enjoy.ALGOS is ALGOS
    assert rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER is HYPERPARAMS_SAMPLER
    assert HYPERPARAMS_SAMPLER["reinforce"] is sample_reinforce_params
    assert HYPERPARAMS_CONVERTER["reinforce"] is convert_reinforce_params


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_sampler_kwargs_build_reinforce(baseline: str) -> None:
    from optuna.trial import FixedTrial
    from torch import nn

    from sb3_course.reinforce import REINFORCE
    from sb3_course.zoo import convert_reinforce_params, sample_reinforce_params

    params = {
        "baseline": baseline,
        "n_episodes": 4,
        "one_minus_gamma": 0.01,
        "learning_rate": 3e-4,
        "normalize_advantage": True,
        "ent_coef": 1e-3,
        "max_grad_norm": 0.5,
        "net_arch": "small",
        "activation_fn": "relu",
        "one_minus_baseline_decay": 0.2,
        "n_value_epochs": 10,
    }
    trial = FixedTrial(params)
    kwargs = sample_reinforce_params(trial, 0, 1, {})
    assert kwargs == convert_reinforce_params(trial.params)
    assert trial.user_attrs["gamma"] == pytest.approx(0.99)
    model = REINFORCE("MlpPolicy", "CartPole-v1", **kwargs)
    assert model.baseline == baseline
    assert model.gamma == pytest.approx(0.99)
    assert model.n_episodes == 4
    assert model.normalize_advantage is True
    assert model.policy_kwargs["activation_fn"] is nn.ReLU
    assert model.policy_kwargs["net_arch"] == dict(pi=[64, 64], vf=[64, 64])
    # Conditional parameters are only sampled for the baseline that uses them
    assert ("baseline_decay" in kwargs) == (baseline == "mean")
    assert ("n_value_epochs" in kwargs) == (baseline == "value")
    if baseline == "mean":
        assert model.baseline_decay == pytest.approx(0.8)
    if baseline == "value":
        assert model.n_value_epochs == 10


def test_sampler_real_trials_roundtrip() -> None:
    import optuna

    from sb3_course.reinforce import REINFORCE
    from sb3_course.zoo import convert_reinforce_params, sample_reinforce_params

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    signature = inspect.signature(REINFORCE.__init__).parameters
    for _ in range(10):
        trial = study.ask()
        kwargs = sample_reinforce_params(trial, 0, 4, {})
        # What the zoo's --trial-id loading computes from the stored trial
        assert kwargs == convert_reinforce_params(trial.params)
        assert set(kwargs) <= set(signature)
        study.tell(trial, 0.0)
    assert len(study.trials) == 10


def test_default_conf_file() -> None:
    from sb3_course.reinforce import REINFORCE
    from sb3_course.zoo import OUR_ALGOS, default_conf_file

    for algo in OUR_ALGOS:
        assert default_conf_file(algo).is_file()
    conf = default_conf_file("reinforce")
    assert conf.samefile(HYPERPARAMS_FILE)
    assert not default_conf_file("nosuchalgo").exists()
    entries = yaml.safe_load(conf.read_text())
    assert {"CartPole-v1", "Acrobot-v1", "LunarLander-v3", "Pendulum-v1", "default"} <= set(entries)
    signature = set(inspect.signature(REINFORCE.__init__).parameters)
    for env_id, entry in entries.items():
        assert entry["policy"] == "MlpPolicy", env_id
        assert float(entry["n_timesteps"]) > 0, env_id
        # Every other key must be a REINFORCE argument (catches typos before a long run)
        assert set(entry) - ZOO_KEYS <= signature, env_id
        assert entry["baseline"] in ("none", "mean", "value"), env_id


def test_with_default_conf() -> None:
    from sb3_course.cli import _pop_option, _with_default_conf
    from sb3_course.zoo import default_conf_file

    ours = ["--conf-file", str(default_conf_file("reinforce"))]
    assert _with_default_conf(["--algo", "reinforce", "-n", "10"]) == [*ours, "--algo", "reinforce", "-n", "10"]
    assert _with_default_conf(["--algo=reinforce"]) == [*ours, "--algo=reinforce"]
    for given in (["-conf", "x.yml"], ["--conf-file", "x.yml"], ["--conf-file=x.yml"], ["--conf", "x.yml"]):
        assert _with_default_conf(["--algo", "reinforce", *given]) == ["--algo", "reinforce", *given]
    assert _with_default_conf(["--algo", "dqn"]) == ["--algo", "dqn"]
    assert _with_default_conf(["--algo"]) == ["--algo"]
    assert _pop_option(["-a", "x", "-o", "f.png", "-w", "5"], ("-o", "--output")) == ("f.png", ["-a", "x", "-w", "5"])
    assert _pop_option(["--output=f.png"], ("-o", "--output")) == ("f.png", [])
    assert _pop_option(["-a", "x"], ("-o", "--output")) == (None, ["-a", "x"])


def test_off_policy_hook_shrinks_buffer(monkeypatch: pytest.MonkeyPatch) -> None:
    from rl_zoo3.utils import ALGOS
    from stable_baselines3 import DQN

    from sb3_course import cli

    calls = []

    class FakeAlgo(DQN):
        @classmethod
        def load(cls, *args, **kwargs):  # type: ignore[override]
            calls.append(kwargs)

    monkeypatch.setitem(ALGOS, "fake_off_policy", FakeAlgo)
    monkeypatch.setattr(cli, "OFF_POLICY", frozenset({"fake_off_policy"}))
    with cli._shrink_replay_buffer(["--algo", "fake_off_policy"]):
        ALGOS["fake_off_policy"].load("model.zip", seed=0)
    assert ALGOS["fake_off_policy"] is FakeAlgo
    with cli._shrink_replay_buffer(["--algo", "dqn"]):
        assert ALGOS["dqn"] is DQN
    assert calls == [{"seed": 0, "buffer_size": 1}]


def test_wheel_contains_hyperparams(tmp_path: Path) -> None:
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("setuptools is not installed: cannot build the wheel without build isolation (offline)")
    # Build from a copy, so that build/ and *.egg-info do not land in the checkout
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(REPO_ROOT / "pyproject.toml", src)
    for name in ("sb3_course", "hyperparams"):
        shutil.copytree(REPO_ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("README.md", "LICENSE"):
        if (REPO_ROOT / name).is_file():
            shutil.copy(REPO_ROOT / name, src)
    dist = tmp_path / "dist"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", str(src), "-w", str(dist)],
        capture_output=True, text=True, timeout=300, check=False, env=_env(),
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    (wheel,) = dist.glob("sb3_course-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        assert "sb3_course/hyperparams/reinforce.yml" in names
        assert archive.read("sb3_course/hyperparams/reinforce.yml") == HYPERPARAMS_FILE.read_bytes()
        assert {"sb3_course/cli.py", "sb3_course/zoo.py", "sb3_course/__main__.py"} <= names
        entry_points = next(name for name in names if name.endswith(".dist-info/entry_points.txt"))
        assert "sb3-course = sb3_course.cli:main" in archive.read(entry_points).decode()
        # Unpacked on sys.path, the packaged file is the one found (through importlib.resources)
        archive.extractall(tmp_path / "site")
    code = (
        "import importlib.resources, sb3_course.zoo as z; "
        "print(z.default_conf_file('reinforce')); print(importlib.resources.files('sb3_course.hyperparams') / 'reinforce.yml')"
    )
    env = {**_env(), "PYTHONPATH": str(tmp_path / "site")}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, _out(proc)
    packaged = tmp_path / "site" / "sb3_course" / "hyperparams" / "reinforce.yml"
    assert [Path(line) for line in proc.stdout.split()] == [packaged, packaged]


def test_shipped_conf_file_is_ours_or_the_zoos():
    import rl_zoo3

    from sb3_course.zoo import default_conf_file, shipped_conf_file

    assert shipped_conf_file("reinforce") == default_conf_file("reinforce")
    zoo_dqn = shipped_conf_file("dqn")
    assert zoo_dqn.is_file() and zoo_dqn.parent == Path(rl_zoo3.__file__).parent / "hyperparams"
    assert "CartPole-v1" in yaml.safe_load(zoo_dqn.read_text())
