"""
FQI through the real entry point (``python -m sb3_course``) in subprocesses with tiny budgets: ``collect`` then
offline ``train``, online ``train`` then ``enjoy`` (which must load with a 1-transition buffer), ``collect`` with a
trained DQN. Every Minari dataset goes to a temporary ``MINARI_DATASETS_PATH``.
"""

import inspect
import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_course.zoo import default_conf_file

PYTHON_M = [sys.executable, "-m", "sb3_course"]
THREADS = ["--num-threads", "1"]
# the shipped file's CartPole-v1 entry with a tiny budget (the run must stay a smoke test)
TINY_PARAMS = ["train_freq:100", "n_iterations:1", "gradient_steps:20", "batch_size:32", "policy_kwargs:dict(net_arch=[16])"]
ZOO_KEYS = {
    "n_timesteps",
    "n_envs",
    "policy",
    "normalize",
    "env_wrapper",
    "vec_env_wrapper",
    "frame_stack",
    "callback",
    "noise_type",
    "noise_std",
}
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


def _env(root: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MINARI_DATASETS_PATH=str(root / "minari"))
    return env


def run(*args: str, cwd: Path, command: list[str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*(command or PYTHON_M), *args], cwd=cwd, env=_env(cwd), capture_output=True, text=True, timeout=timeout, check=False
    )


def _out(proc: subprocess.CompletedProcess) -> str:
    return f"--- stdout\n{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}"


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
    proc = run(
        "collect", "--env", "CartPole-v1", "--random", "--n-steps", "500", "--dataset-id", "test/random-v0", cwd=tmp_path
    )
    assert proc.returncode == 0, _out(proc)
    assert "Recorded 500 steps" in proc.stdout
    assert (tmp_path / "minari" / "test" / "random-v0").is_dir()

    train = ["train", "--algo", "fqi", "--env", "CartPole-v1", "-n", "300", "-f", "logs", *THREADS]
    params = ["-params", "dataset:'test/random-v0'", "gradient_steps:50", "batch_size:32"]
    proc = run(*train, *conf_args(tmp_path), *params, "--eval-freq", "100", "--eval-episodes", "2", cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
    run_folder = tmp_path / "logs" / "fqi" / "CartPole-v1_1"
    model_path = run_folder / "CartPole-v1.zip"
    assert model_path.is_file(), _out(proc)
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
    train = ["train", "--algo", "fqi", "--env", "CartPole-v1", "-n", "500", "-f", "logs", *THREADS, *conf_args(tmp_path)]
    proc = run(*train, *overrides, cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
    if default_conf_file("fqi").is_file():
        assert f"Loading hyperparameters from: {default_conf_file('fqi')}" in proc.stdout
    run_folder = tmp_path / "logs" / "fqi" / "CartPole-v1_1"
    data = saved_data(run_folder / "CartPole-v1.zip")
    assert data["num_timesteps"] == 500 and data["_n_iterations"] == 5
    assert data["buffer_size"] >= 100_000
    assert monitor_episodes(run_folder) > 0

    (tmp_path / "spy.py").write_text(textwrap.dedent(BUFFER_SPY))
    enjoy = ["enjoy", "--algo", "fqi", "--env", "CartPole-v1", "-f", "logs", "--exp-id", "1", "-n", "60", "--no-render"]
    env = {**_env(tmp_path), "BUFFER_SIZES_FILE": str(tmp_path / "sizes.json")}
    proc = subprocess.run(
        [sys.executable, str(tmp_path / "spy.py"), *enjoy, *THREADS],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, _out(proc)
    assert "Mean reward" in proc.stdout or "Episode Reward" in proc.stdout, _out(proc)
    # the saved buffer_size was 100k+: enjoy loaded the model with a 1-transition buffer, and built no other
    assert json.loads((tmp_path / "sizes.json").read_text()) == [1]


def test_collect_with_a_trained_dqn(tmp_path, monkeypatch):
    proc = run("train", "--algo", "dqn", "--env", "CartPole-v1", "-n", "300", "-f", "logs", *THREADS, cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
    model_path = tmp_path / "logs" / "dqn" / "CartPole-v1_1" / "CartPole-v1.zip"
    assert model_path.is_file()
    collect = ["collect", "--env", "CartPole-v1", "--model", str(model_path), "--algo", "dqn", "--n-steps", "200"]
    proc = run(*collect, "--dataset-id", "test/dqn-v0", "--device", "cpu", cwd=tmp_path)
    assert proc.returncode == 0, _out(proc)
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
    from sb3_course.cli import main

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


def test_shipped_hyperparameters():
    import rl_zoo3.exp_manager

    from sb3_course import FQI
    from sb3_course.zoo import register_with_zoo

    register_with_zoo()  # policy_kwargs strings are evaluated where the zoo does, with our names (DQN2013CNN)
    conf = default_conf_file("fqi")
    if not conf.is_file():
        pytest.skip("hyperparams/fqi.yml does not exist yet")
    entries = yaml.safe_load(conf.read_text())
    envs = {"CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3", "Pendulum-v1", "MountainCarContinuous-v0"}
    assert envs | {"atari", "default"} <= set(entries)
    signature = set(inspect.signature(FQI.__init__).parameters)
    for env_id, entry in entries.items():
        assert entry["policy"] in FQI.policy_aliases, env_id
        assert float(entry["n_timesteps"]) > 0, env_id
        # every other key is an FQI argument (catches typos before a long run)
        assert set(entry) - ZOO_KEYS <= signature, env_id
        kwargs = {key: value for key, value in entry.items() if key not in ZOO_KEYS}
        if isinstance(kwargs.get("policy_kwargs"), str):
            kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"], vars(rl_zoo3.exp_manager))
        if env_id in envs:
            # the values are accepted (the constructor's checks), the policy kwargs build the networks
            FQI(entry["policy"], env_id, **{**kwargs, "buffer_size": 10}, device="cpu")


def test_sampler_builds_fqi():
    from optuna.trial import FixedTrial

    from sb3_course import FQI
    from sb3_course.zoo import convert_fqi_params, sample_fqi_params

    params = {
        "train_freq": 500,
        "n_iterations": 5,
        "gradient_steps": 50,
        "batch_size": 64,
        "one_minus_gamma": 0.01,
        "learning_rate": 3e-4,
        "exploration_fraction": 0.2,
        "exploration_final_eps": 0.05,
        "double_q": True,
        "loss": "mse",
        "net_arch": "small",
    }
    trial = FixedTrial(params)
    kwargs = sample_fqi_params(trial, 0, 1, {})
    assert kwargs == convert_fqi_params(trial.params)
    assert trial.user_attrs["gamma"] == pytest.approx(0.99)
    model = FQI("MlpPolicy", "CartPole-v1", **kwargs, buffer_size=10, device="cpu")
    assert (model.n_iterations, model.gradient_steps, model.double_q, model.loss) == (5, 50, True, "mse")
    assert model.gamma == pytest.approx(0.99)
    assert model.policy.net_arch == [64, 64]
