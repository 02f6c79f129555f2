"""
The ``sb3-course`` launcher through its real entry points (the ``sb3-course`` script, ``python -m sb3_course``) in
subprocesses with tiny budgets: ``train`` / ``enjoy`` / ``record-video`` / the plots / ``-optimize`` for our
algorithms and a stock one, FQI's ``collect`` then offline ``train``, and the course's callbacks from a yml
``callback:`` entry. Minari datasets go to a temporary ``MINARI_DATASETS_PATH``. (In-process checks of the zoo
registration, the hyperparameter files and the samplers: test_zoo.py.)
"""

import csv
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml
from helpers.envs import dataset_episodes
from helpers.launcher import headless_env, output, run_module

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.launcher.zoo import default_conf_file
from sb3_course.offline.datasets import load_dataset

REPO_ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).parent / "sb3-course"
TRAIN_TINY = ["--env", "CartPole-v1", "-n", "600", "--eval-freq", "300", "--eval-episodes", "2", "--num-threads", "1"]
THREADS = ["--num-threads", "1"]


def _command(via_module: bool) -> list[str]:
    if via_module:
        return [sys.executable, "-m", "sb3_course"]
    if not SCRIPT.is_file():
        pytest.skip(f"console script not installed next to {sys.executable}")
    return [str(SCRIPT)]


def run_cli(*args: str, cwd: Path, via_module: bool = False, timeout: float = 120) -> subprocess.CompletedProcess:
    """
    Run ``sb3-course ARGS`` (or ``python -m sb3_course ARGS``).

    :return: the finished process, stdout and stderr as text
    """
    return run_module(*args, cwd=cwd, command=_command(via_module), timeout=timeout)


def minari_env(root: Path) -> dict[str, str]:
    """The environment of a subprocess whose Minari datasets live in ``root/minari``."""
    return headless_env(MINARI_DATASETS_PATH=str(root / "minari"))


def run_with_datasets(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python -m sb3_course ARGS``, its Minari datasets in ``cwd/minari``."""
    return run_module(*args, cwd=cwd, env=minari_env(cwd), timeout=timeout)


# ---- the commands ---------------------------------------------------------------------------------------------------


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
        procs.append(
            subprocess.Popen(cmd, cwd=root, env=headless_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        )
    stdouts = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, output(subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr))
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
    from sb3_course.launcher import COMMANDS

    proc = run_cli("--help", cwd=tmp_path)
    assert proc.returncode == 0, output(proc)
    for name in ("train", "enjoy", "record-video", "plot-train", "all-plots", "plot-from-file"):
        assert name in COMMANDS
        assert f"    {name}" in proc.stdout
    assert "reinforce" in proc.stdout


def test_unknown_command(tmp_path: Path) -> None:
    proc = run_cli("trian", "--algo", "reinforce", cwd=tmp_path, via_module=True)
    assert proc.returncode == 2, output(proc)
    assert "unknown command 'trian'" in proc.stderr
    assert "train, enjoy, record-video, plot-train, all-plots, plot-from-file" in proc.stderr


def test_unknown_algo_lists_ours_and_stock(tmp_path: Path) -> None:
    proc = run_cli("train", "--algo", "nosuchalgo", "--env", "CartPole-v1", cwd=tmp_path, via_module=True)
    assert proc.returncode == 2, output(proc)
    assert "sb3-course train: error: argument --algo: invalid choice: 'nosuchalgo'" in proc.stderr
    assert "'reinforce'" in proc.stderr
    assert "'dqn'" in proc.stderr
    assert not (tmp_path / "logs").exists()


def test_train_reinforce_uses_our_hyperparams(trained: tuple[Path, list[str]]) -> None:
    from sb3_course.launcher.zoo import default_conf_file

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
    assert proc.returncode == 0, output(proc)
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
    assert proc.returncode == 0, output(proc)
    assert _loaded_conf(proc.stdout) == conf
    with open(tmp_path / "logs" / "reinforce" / "CartPole-v1_1" / "CartPole-v1" / "config.yml") as f:
        assert dict(yaml.load(f, Loader=yaml.UnsafeLoader)) == entry


def test_enjoy(trained: tuple[Path, list[str]]) -> None:
    root, _ = trained
    proc = run_cli(
        "enjoy", "--algo", "reinforce", "--env", "CartPole-v1", "-f", "logs", "--no-render", "-n", "300", "--exp-id", "1",
        cwd=root,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert f"Loading {Path('logs', 'reinforce', 'CartPole-v1_1', 'CartPole-v1.zip')}" in proc.stdout
    assert "Mean reward:" in proc.stdout


def test_record_video(trained: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, _ = trained
    videos = tmp_path / "videos"
    proc = run_cli(
        "record-video", "--algo", "reinforce", "--env", "CartPole-v1", "-f", "logs", "-n", "20", "--exp-id", "1",
        "-o", str(videos), cwd=root,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert len(list(videos.glob("*.mp4"))) == 1, output(proc)


def test_optimize_then_train_from_trial(tmp_path: Path) -> None:
    study = ["--storage", "logs/study.log", "--study-name", "tiny"]
    proc = run_cli(
        "train", "--algo", "reinforce", "--env", "CartPole-v1", "-optimize", "--n-trials", "2", "-n", "600",
        "--n-evaluations", "1", "--n-jobs", "1", "--sampler", "random", "--pruner", "none", "--no-optim-plots",
        "--num-threads", "1", "--seed", "0", "-f", "logs", *study, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert "Number of finished trials:  2" in proc.stdout
    reports = list((tmp_path / "logs" / "reinforce").glob("report_CartPole-v1_2-trials-600-random-none_*.csv"))
    assert len(reports) == 1, output(proc)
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
    assert proc.returncode == 0, output(proc)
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
    assert proc.returncode == 0, output(proc)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"Saved figure to {figure}" in proc.stdout


def test_all_plots_then_plot_from_file(trained: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, _ = trained
    results = tmp_path / "results"
    proc = run_cli(
        "all-plots", "-a", "reinforce", "-e", "CartPole-v1", "-f", "logs", "-o", str(results), "--no-display", cwd=root
    )
    assert proc.returncode == 0, output(proc)
    assert "|CartPole-v1 |" in proc.stdout
    assert results.with_suffix(".pkl").is_file()
    # plot_from_file needs at least 2 runs per algo/env (the zoo skips single runs, then fails)
    figure = tmp_path / "results_plot"
    proc = run_cli("plot-from-file", "-i", str(results), "-o", str(figure), "--format", "png", "-r", cwd=root)
    assert proc.returncode == 0, output(proc)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_from_file_help_imports_rliable(tmp_path: Path) -> None:
    proc = run_cli("plot-from-file", "--help", cwd=tmp_path)
    assert proc.returncode == 0, output(proc)
    assert "--rliable" in proc.stdout
    # plot_from_file silently ignores a failed rliable import: check it imports (arch vs pandas 3)
    import rliable.library  # noqa: F401


# ---- the tabular methods -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("algo", "env_id"), [("qlearning", "FrozenLake-v1"), ("sarsa", "GridWorld-v0"), ("expected_sarsa", "Taxi-v4")]
)
def test_launcher_train_and_enjoy(tmp_path, algo, env_id):
    proc = run_module(
        "train", "--algo", algo, "--env", env_id, "-n", "2000", "--eval-freq", "500", "--eval-episodes", "5",
        "--seed", "0", "--num-threads", "1", "-f", "logs", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc, tail=3000)
    assert f"Loading hyperparameters from: {REPO_ROOT / 'hyperparams' / f'{algo}.yml'}" in proc.stdout
    run = tmp_path / "logs" / algo / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file() and (run / "evaluations.npz").is_file()
    loaded = {"qlearning": QLearning, "sarsa": SARSA, "expected_sarsa": ExpectedSARSA}[algo].load(run / f"{env_id}.zip")
    assert loaded.num_timesteps == 2000
    proc = run_module("enjoy", "--algo", algo, "--env", env_id, "-f", "logs", "--no-render", "-n", "300", cwd=tmp_path)
    assert proc.returncode == 0, output(proc, tail=3000)
    assert "Mean reward:" in proc.stdout


# ---- FQI: collect, then train offline; train online, then enjoy with a 1-transition buffer ---------------------------


# the shipped file's CartPole-v1 entry with a tiny budget (the run must stay a smoke test)
TINY_PARAMS = ["train_freq:100", "n_iterations:1", "gradient_steps:20", "batch_size:32", "policy_kwargs:dict(net_arch=[16])"]


TINY_CONF = """
CartPole-v1:
  n_timesteps: 500
  policy: 'MlpPolicy'
  train_freq: 100
  n_iterations: 1
  gradient_steps: 20
  batch_size: 32
  buffer_size: 100000
  policy_kwargs: "dict(net_arch=[16])"
"""


# Runs an sb3-course command as `python -m sb3_course` does, recording the size of every replay buffer created
BUFFER_SPY = """
import atexit, json, os, runpy, sys
from stable_baselines3.common import buffers
sizes = []
original = buffers.ReplayBuffer.__init__
def init(self, buffer_size, *args, **kwargs):
    sizes.append(int(buffer_size))
    original(self, buffer_size, *args, **kwargs)
buffers.ReplayBuffer.__init__ = init
atexit.register(lambda: open(os.environ["BUFFER_SIZES_FILE"], "w").write(json.dumps(sizes)))
runpy.run_module("sb3_course", run_name="__main__", alter_sys=True)
"""


def conf_args(cwd: Path) -> list[str]:
    """The shipped hyperparams/fqi.yml (the default) with tiny-budget overrides, or a tiny file while none ships."""
    if default_conf_file("fqi").is_file():
        return []
    (cwd / "fqi_tiny.yml").write_text(TINY_CONF)
    return ["-conf", str(cwd / "fqi_tiny.yml")]


def saved_data(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        return json.loads(archive.read("data"))


def monitor_episodes(run_folder: Path) -> int:
    lines = (run_folder / "0.monitor.csv").read_text().splitlines()
    assert lines[1] == "r,l,t"
    return len(lines) - 2


def test_collect_then_offline_train(tmp_path):
    proc = run_with_datasets(
        "collect", "--env", "CartPole-v1", "--random", "--n-steps", "500", "--dataset-id", "test/random-v0", cwd=tmp_path
    )
    assert proc.returncode == 0, output(proc, tail=3000)
    assert "Recorded 500 steps" in proc.stdout
    assert (tmp_path / "minari" / "test" / "random-v0").is_dir()

    train = ["train", "--algo", "fqi", "--env", "CartPole-v1", "-n", "300", "-f", "logs", *THREADS]
    params = ["-params", "dataset:'test/random-v0'", "gradient_steps:50", "batch_size:32"]
    proc = run_with_datasets(*train, *conf_args(tmp_path), *params, "--eval-freq", "100", "--eval-episodes", "2", cwd=tmp_path)
    assert proc.returncode == 0, output(proc, tail=3000)
    run_folder = tmp_path / "logs" / "fqi" / "CartPole-v1_1"
    model_path = run_folder / "CartPole-v1.zip"
    assert model_path.is_file(), output(proc, tail=3000)
    data = saved_data(model_path)
    assert data["dataset"] == "test/random-v0"
    assert data["num_timesteps"] == 300 and data["gradient_steps"] == 50
    assert data["_n_updates"] == 300 and data["_n_iterations"] == 6
    # offline: the training env was never stepped, the zoo's EvalCallback counted gradient steps
    assert monitor_episodes(run_folder) == 0
    evaluations = np.load(run_folder / "evaluations.npz")
    np.testing.assert_array_equal(evaluations["timesteps"], [100, 200, 300])


def test_online_train_then_enjoy(tmp_path):
    overrides = ["-params", *TINY_PARAMS] if default_conf_file("fqi").is_file() else []
    train = ["train", "--algo", "fqi", "--env", "CartPole-v1", "-n", "500", "--seed", "0", "-f", "logs", *THREADS]
    proc = run_with_datasets(*train, *conf_args(tmp_path), *overrides, cwd=tmp_path)
    assert proc.returncode == 0, output(proc, tail=3000)
    if default_conf_file("fqi").is_file():
        assert f"Loading hyperparameters from: {default_conf_file('fqi')}" in proc.stdout
    run_folder = tmp_path / "logs" / "fqi" / "CartPole-v1_1"
    data = saved_data(run_folder / "CartPole-v1.zip")
    assert data["num_timesteps"] == 500 and data["_n_iterations"] == 5
    assert data["buffer_size"] >= 100_000
    assert monitor_episodes(run_folder) > 0

    (tmp_path / "spy.py").write_text(textwrap.dedent(BUFFER_SPY))
    # (600 steps: CartPole's time limit of 500 ends an episode even when the greedy policy balances)
    enjoy = ["enjoy", "--algo", "fqi", "--env", "CartPole-v1", "-f", "logs", "--exp-id", "1", "-n", "600", "--no-render"]
    env = {**minari_env(tmp_path), "BUFFER_SIZES_FILE": str(tmp_path / "sizes.json")}
    proc = subprocess.run(
        [sys.executable, str(tmp_path / "spy.py"), *enjoy, *THREADS],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc, tail=3000)
    assert "Mean reward" in proc.stdout or "Episode Reward" in proc.stdout, output(proc, tail=3000)
    # the saved buffer_size was 100k+: enjoy loaded the model with a 1-transition buffer, and built no other
    assert json.loads((tmp_path / "sizes.json").read_text()) == [1]


def test_collect_with_a_trained_dqn(tmp_path, monkeypatch):
    proc = run_with_datasets(
        "train", "--algo", "dqn", "--env", "CartPole-v1", "-n", "300", "-f", "logs", *THREADS, cwd=tmp_path
    )
    assert proc.returncode == 0, output(proc, tail=3000)
    model_path = tmp_path / "logs" / "dqn" / "CartPole-v1_1" / "CartPole-v1.zip"
    assert model_path.is_file()
    collect = ["collect", "--env", "CartPole-v1", "--model", str(model_path), "--algo", "dqn", "--n-steps", "200"]
    proc = run_with_datasets(*collect, "--dataset-id", "test/dqn-v0", "--device", "cpu", cwd=tmp_path)
    assert proc.returncode == 0, output(proc, tail=3000)
    assert "Recorded 200 steps" in proc.stdout

    # the recorded actions are the DQN's greedy ones (epsilon 0)
    import minari
    from stable_baselines3 import DQN

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    dataset = minari.load_dataset("test/dqn-v0")
    assert dataset.total_steps == 200
    assert dataset.storage.metadata["algorithm_name"] == "DQN"
    dqn = DQN.load(model_path, device="cpu", buffer_size=1)
    for episode in dataset.iterate_episodes():
        np.testing.assert_array_equal(episode.actions, dqn.predict(episode.observations[:-1], deterministic=True)[0])


def test_collect_argument_errors(tmp_path, monkeypatch, capsys):
    from sb3_course.launcher import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for argv, message in [
        (["--env", "CartPole-v1", "--model", "m.zip", "--n-steps", "5", "--dataset-id", "t/x-v0"], "--model needs --algo"),
        (["--env", "CartPole-v1", "--random", "--model", "m.zip", "--n-steps", "5", "--dataset-id", "t/x-v0"], "not allowed"),
        (["--env", "CartPole-v1", "--n-steps", "5", "--dataset-id", "t/x-v0"], "--random --model"),
    ]:
        with pytest.raises(SystemExit) as excinfo:
            main(["collect", *argv])
        assert excinfo.value.code == 2
        error = capsys.readouterr().err
        assert message in error, error
    with pytest.raises(SystemExit):
        main(
            [
                "collect",
                "--env",
                "CartPole-v1",
                "--model",
                "m.zip",
                "--algo",
                "nosuch",
                "--n-steps",
                "5",
                "--dataset-id",
                "t/x-v0",
            ]
        )
    error = capsys.readouterr().err
    assert "fqi" in error and "dqn" in error and "'nosuch'" in error


# ---- the course's callbacks from a yml `callback:` entry, with stock DQN, A2C and PPO -------------------------------


ZOO_ALGOS: dict[str, dict[str, Any]] = {
    # n_timesteps is a whole number of rollouts; the evaluations run at 500 and 1000 timesteps
    "dqn": dict(n_envs=1, n_timesteps=1000, learning_starts=100, buffer_size=1000, batch_size=32, train_freq=4),
    "a2c": dict(n_envs=2, n_timesteps=1000, n_steps=5),
    "ppo": dict(n_envs=2, n_timesteps=1024, n_steps=128, batch_size=64, n_epochs=2),
}


def _zoo_entry(algo: str) -> dict[str, Any]:
    entry: dict[str, Any] = {**ZOO_ALGOS[algo], "policy": "MlpPolicy", "policy_kwargs": "dict(net_arch=[16])"}
    eval_freq = 500 // entry["n_envs"]
    entry["callback"] = [
        # first: the zoo calls callbacks[0].on_training_end() once more after learn()
        {"sb3_course.callbacks.DatasetRecorderCallback": {"dataset_id": f"cartpole/{algo}-v0", "flush_every": 200}},
        {"sb3_course.callbacks.QValueBiasCallback": {"eval_freq": eval_freq, "n_eval_episodes": 2}},
        {"sb3_course.callbacks.SolvedCallback": {"threshold": 5, "eval_freq": eval_freq, "n_eval_episodes": 2, "verbose": 1}},
    ]
    return entry


def _run_zoo(root: Path) -> dict[str, subprocess.CompletedProcess]:
    """One tiny ``sb3-course train`` run per algorithm, in parallel, with the three callbacks in its yml."""
    env = minari_env(root)
    procs = {}
    for algo in ZOO_ALGOS:
        conf = root / f"{algo}.yml"
        conf.write_text(yaml.safe_dump({"CartPole-v1": _zoo_entry(algo)}))
        command = [sys.executable, "-m", "sb3_course", "train", "--algo", algo, "--env", "CartPole-v1", "--conf-file",
                   str(conf), "-f", str(root / "logs"), "--seed", "0", "--num-threads", "1", "--eval-freq", "-1"]  # fmt: skip
        procs[algo] = subprocess.Popen(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = {}
    for algo, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        runs[algo] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    return runs


def _table_values(stdout: str, key: str) -> list[float]:
    """The values of ``key`` in the logger's stdout tables (``|    key    | value |``)."""
    values = []
    for line in stdout.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0] == key:
            values.append(float(cells[1]))
    return values


def _monitor_lengths(run: Path) -> list[int]:
    lengths = []
    for path in sorted(run.glob("*.monitor.csv")):
        with open(path) as f:
            next(f)  # the json header
            lengths += [int(row["l"]) for row in csv.DictReader(f)]
    return lengths


def _check_zoo_run(algo: str, proc: subprocess.CompletedProcess, root: Path) -> None:
    assert proc.returncode == 0, f"--- {algo} stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"
    n_timesteps, n_envs = ZOO_ALGOS[algo]["n_timesteps"], ZOO_ALGOS[algo]["n_envs"]
    # QValueBiasCallback: two evaluations, logged with their timestep
    assert len(_table_values(proc.stdout, "q_bias_mean")) == 2, algo
    assert all(np.isfinite(_table_values(proc.stdout, "q_mean"))), algo
    # SolvedCallback: solved at the first evaluation (any CartPole episode lasts more than 5 steps)
    assert "Solved at num_timesteps=500: mean reward" in proc.stdout, algo
    assert _table_values(proc.stdout, "solved_at") == [500.0, 500.0], algo
    # DatasetRecorderCallback: every transition of every env, the completed episodes as the Monitor files saw them
    recorded = dataset_episodes(f"cartpole/{algo}-v0")
    assert sum(len(episode) for episode in recorded) == n_timesteps, algo
    completed = [len(episode) for episode in recorded if episode.terminations[-1]]
    assert all(len(episode) < 500 for episode in recorded)  # no time-limit truncation: the rest was cut by the end
    assert sorted(completed) == sorted(_monitor_lengths(root / "logs" / algo / "CartPole-v1_1")), algo
    assert len(completed) > 10 and 1 <= len(recorded) - len(completed) <= n_envs, algo
    import minari

    assert minari.load_dataset(f"cartpole/{algo}-v0").storage.metadata["algorithm_name"] == algo.upper()
    cartpole = gym.make("CartPole-v1")
    assert load_dataset(f"cartpole/{algo}-v0", cartpole.observation_space, cartpole.action_space).size() == n_timesteps


def test_launcher_runs_the_callbacks_from_a_yml_entry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # one test for the three runs: under xdist they run once, in parallel
    runs = _run_zoo(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for algo, proc in runs.items():
        _check_zoo_run(algo, proc, tmp_path)
