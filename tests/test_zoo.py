"""
The launcher's in-process half (``sb3_course.launcher.zoo``, ``sb3_course.launcher``): the registration in the zoo's
tables, the shipped hyperparameter files of our five algorithms, the optuna samplers and their converters, the default conf
file, enjoy's small replay buffer, and the wheel that ships ``hyperparams/``. (The commands in subprocesses:
test_cli.py.)
"""

import importlib.util
import inspect
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers.algos import DEFAULT_ENV, MODEL_LIST, TABULAR, ZOO_NAMES, policy_for
from helpers.launcher import headless_env, output
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_course import FQI, REINFORCE
from sb3_course.launcher import registry
from sb3_course.launcher.hyperparams_opt import (
    convert_fqi_params,
    convert_reinforce_params,
    convert_tabular_params,
    sample_fqi_params,
    sample_reinforce_params,
    sample_tabular_params,
)
from sb3_course.launcher.zoo import default_conf_file, register_with_zoo

REPO_ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS_FILE = REPO_ROOT / "hyperparams" / "reinforce.yml"
# the keys of a zoo hyperparameter entry that the zoo consumes itself (not passed to the algorithm's constructor)
ZOO_KEYS = {"n_timesteps", "n_envs", "policy", "normalize", "env_wrapper", "vec_env_wrapper", "frame_stack", "callback"}
CONSUMED_KEYS: dict[type[BaseAlgorithm], set[str]] = {
    REINFORCE: ZOO_KEYS,
    FQI: ZOO_KEYS | {"noise_type", "noise_std"},
    **{algo: {"n_timesteps", "n_envs", "policy"} for algo in TABULAR},
}
# the envs each shipped file tunes (besides ``default``); each of them builds the model
SHIPPED_ENVS: dict[type[BaseAlgorithm], set[str]] = {
    REINFORCE: {"CartPole-v1", "Acrobot-v1", "LunarLander-v3", "Pendulum-v1"},
    FQI: {"CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3", "Pendulum-v1", "MountainCarContinuous-v0"},
    **{algo: {"FrozenLake-v1", "CliffWalking-v1", "Taxi-v4", "GridWorld-v0"} for algo in TABULAR},
}
# FQI also ships an ``atari`` entry
OTHER_ENTRIES: dict[type[BaseAlgorithm], set[str]] = {FQI: {"atari"}}


def small(algo: type[BaseAlgorithm]) -> dict[str, Any]:
    """What keeps a model cheap to build: FQI's replay buffer of 10 transitions."""
    return dict(buffer_size=10) if algo is FQI else {}


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_shipped_hyperparameters(algo):
    """The shipped hyperparams/ALGO.yml: its envs, keys the constructor takes (catches typos before a long run)."""
    import rl_zoo3.exp_manager
    import rl_zoo3.utils

    register_with_zoo()  # policy_kwargs strings are evaluated where the zoo does, with our names (DQN2013CNN)
    name = ZOO_NAMES[algo]
    # ours come through the entry points of our distribution, as a plugin's do
    found = registry.algorithm(name)
    assert found is not None and found.algorithm_class is algo and found.source.startswith("sb3-course ")
    # enjoy loads the off-policy algorithms with a 1-transition replay buffer; the others have none
    assert found.off_policy == (algo is FQI) == registry.off_policy(name)
    conf = default_conf_file(name)
    assert conf.is_file() and conf.samefile(REPO_ROOT / "hyperparams" / f"{name}.yml")
    assert found.plugin is not None and found.plugin.conf_file() == conf
    entries = yaml.safe_load(conf.read_text())
    assert SHIPPED_ENVS[algo] | OTHER_ENTRIES.get(algo, set()) | {"default"} <= set(entries)
    signature = set(inspect.signature(algo.__init__).parameters)
    for env_id, entry in entries.items():
        assert entry["policy"] in algo.policy_aliases, env_id
        if algo is REINFORCE:
            assert entry["policy"] == "MlpPolicy", env_id
            assert entry["baseline"] in ("none", "mean", "value"), env_id
        if algo in TABULAR:
            assert entry["policy"] == "TabularPolicy", env_id
        assert float(entry["n_timesteps"]) > 0, env_id
        # every other key is an argument of the algorithm
        assert set(entry) - CONSUMED_KEYS[algo] <= signature, env_id
        kwargs = {key: value for key, value in entry.items() if key not in CONSUMED_KEYS[algo]}
        if isinstance(kwargs.get("policy_kwargs"), str):
            kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"], vars(rl_zoo3.exp_manager))
        for key, value in kwargs.items():
            # the zoo's linear schedules, as it builds them
            if isinstance(value, str) and value.startswith("lin_"):
                kwargs[key] = rl_zoo3.utils.linear_schedule(float(value.removeprefix("lin_")))
        if env_id in SHIPPED_ENVS[algo]:
            # the values are accepted (the constructor's checks), the policy kwargs build the networks
            algo(entry["policy"], env_id, **{**kwargs, **small(algo)}, device="cpu")


# sampler, converter, n_envs given to the sampler
SAMPLERS: dict[type[BaseAlgorithm], tuple[Any, Any, int]] = {
    REINFORCE: (sample_reinforce_params, convert_reinforce_params, 4),
    FQI: (sample_fqi_params, convert_fqi_params, 1),
    **{algo: (sample_tabular_params, convert_tabular_params, 1) for algo in TABULAR},
}


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_sampler_real_trials_roundtrip(algo):
    """Random optuna trials: the converter gives back the sampled kwargs (the zoo's --trial-id), which build the model."""
    import optuna

    sample, convert, n_envs = SAMPLERS[algo]
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    signature = inspect.signature(algo.__init__).parameters
    for _ in range(10):
        trial = study.ask()
        kwargs = sample(trial, 0, n_envs, {})
        # what the zoo's --trial-id loading computes from the stored trial
        assert kwargs == convert(trial.params)
        assert set(kwargs) <= set(signature)
        model = algo(policy_for(algo, None), DEFAULT_ENV[algo], **kwargs, **small(algo), device="cpu")
        assert model.gamma == pytest.approx(trial.user_attrs["gamma"])
        if algo in TABULAR:
            assert model.policy.initial_q == kwargs["policy_kwargs"]["initial_q"]
        study.tell(trial, 0.0)
    assert len(study.trials) == 10


def test_register_with_zoo() -> None:
    import rl_zoo3.enjoy
    import rl_zoo3.exp_manager
    import rl_zoo3.train
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS
    from stable_baselines3 import DQN

    from sb3_course.launcher.hyperparams_opt import convert_reinforce_params, sample_reinforce_params
    from sb3_course.launcher.zoo import register_with_zoo
    from sb3_course.reinforce import REINFORCE

    register_with_zoo()
    n_algos, n_samplers = len(ALGOS), len(HYPERPARAMS_SAMPLER)
    register_with_zoo()
    assert (len(ALGOS), len(HYPERPARAMS_SAMPLER)) == (n_algos, n_samplers)
    assert set(ZOO_NAMES.values()) <= set(ALGOS)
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

    from sb3_course.launcher.hyperparams_opt import convert_reinforce_params, sample_reinforce_params
    from sb3_course.reinforce import REINFORCE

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


def test_sampler_builds_fqi():
    from optuna.trial import FixedTrial

    from sb3_course import FQI
    from sb3_course.launcher.hyperparams_opt import convert_fqi_params, sample_fqi_params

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
        "iterate_averaging": 0.3,
        "net_arch": "small",
        "n_critics": 2,
    }
    trial = FixedTrial(params)
    kwargs = sample_fqi_params(trial, 0, 1, {})
    assert kwargs == convert_fqi_params(trial.params)
    assert trial.user_attrs["gamma"] == pytest.approx(0.99)
    model = FQI("MlpPolicy", "CartPole-v1", **kwargs, buffer_size=10, device="cpu")
    assert (model.n_iterations, model.gradient_steps, model.double_q, model.loss) == (5, 50, True, "mse")
    assert model.iterate_averaging == 0.3
    assert model.gamma == pytest.approx(0.99)
    assert model.policy.net_arch == [64, 64]
    assert model.policy.n_critics == 2
    # a trial of a study made before n_critics was sampled still converts
    old = {key: value for key, value in params.items() if key not in ("n_critics", "iterate_averaging")}
    assert convert_fqi_params(old)["policy_kwargs"] == {"net_arch": [64, 64], "n_critics": 1}


def test_default_conf_file() -> None:
    from sb3_course.launcher.zoo import default_conf_file

    for algo in ZOO_NAMES.values():
        assert default_conf_file(algo).is_file()
    conf = default_conf_file("reinforce")
    assert conf.samefile(HYPERPARAMS_FILE)
    assert not default_conf_file("nosuchalgo").exists()
    # (its entries: test_shipped_hyperparameters)


def test_with_default_conf() -> None:
    from sb3_course.launcher.commands.zoo_commands import _with_default_conf
    from sb3_course.launcher.errors import pop_option
    from sb3_course.launcher.zoo import default_conf_file

    ours = ["--conf-file", str(default_conf_file("reinforce"))]
    assert _with_default_conf(["--algo", "reinforce", "-n", "10"]) == [*ours, "--algo", "reinforce", "-n", "10"]
    assert _with_default_conf(["--algo=reinforce"]) == [*ours, "--algo=reinforce"]
    for given in (["-conf", "x.yml"], ["--conf-file", "x.yml"], ["--conf-file=x.yml"], ["--conf", "x.yml"]):
        assert _with_default_conf(["--algo", "reinforce", *given]) == ["--algo", "reinforce", *given]
    assert _with_default_conf(["--algo", "dqn"]) == ["--algo", "dqn"]
    assert _with_default_conf(["--algo"]) == ["--algo"]
    assert pop_option(["-a", "x", "-o", "f.png", "-w", "5"], ("-o", "--output")) == ("f.png", ["-a", "x", "-w", "5"])
    assert pop_option(["--output=f.png"], ("-o", "--output")) == ("f.png", [])
    assert pop_option(["-a", "x"], ("-o", "--output")) == (None, ["-a", "x"])


def test_off_policy_hook_shrinks_buffer(monkeypatch: pytest.MonkeyPatch) -> None:
    from rl_zoo3.utils import ALGOS
    from stable_baselines3 import DQN

    from sb3_course.launcher import files as cli_files

    calls = []

    class FakeAlgo(DQN):
        @classmethod
        def load(cls, *args, **kwargs):  # type: ignore[override]
            calls.append(kwargs)

    monkeypatch.setitem(ALGOS, "fake_off_policy", FakeAlgo)
    monkeypatch.setattr(registry, "off_policy", lambda name: name == "fake_off_policy")
    # (--trust-pickle: the class's own load, called with buffer_size=1)
    with cli_files.checked_loading("fake_off_policy", ["--algo", "fake_off_policy", "--trust-pickle"]) as argv:
        ALGOS["fake_off_policy"].load("model.zip", seed=0)
    assert argv == ["--algo", "fake_off_policy"]
    assert ALGOS["fake_off_policy"] is FakeAlgo
    with cli_files.checked_loading("dqn", ["--algo", "dqn", "--trust-pickle"]):
        assert issubclass(ALGOS["dqn"], DQN)  # (the zoo passes buffer_size=1 itself to its own off-policy algorithms)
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
        capture_output=True, text=True, timeout=300, check=False, env=headless_env(),
    )  # fmt: skip
    assert proc.returncode == 0, output(proc)
    (wheel,) = dist.glob("sb3_course-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        assert "sb3_course/hyperparams/reinforce.yml" in names
        assert archive.read("sb3_course/hyperparams/reinforce.yml") == HYPERPARAMS_FILE.read_bytes()
        assert {"sb3_course/launcher/__init__.py", "sb3_course/launcher/zoo.py", "sb3_course/__main__.py"} <= names
        entry_points = next(name for name in names if name.endswith(".dist-info/entry_points.txt"))
        assert "sb3-course = sb3_course.launcher:main" in archive.read(entry_points).decode()
        # Unpacked on sys.path, the packaged file is the one found (through importlib.resources)
        archive.extractall(tmp_path / "site")
    code = (
        "import importlib.resources, sb3_course.launcher.zoo as z; "
        "print(z.default_conf_file('reinforce')); print(importlib.resources.files('sb3_course.hyperparams') / 'reinforce.yml')"
    )
    env = {**headless_env(), "PYTHONPATH": str(tmp_path / "site")}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, output(proc)
    packaged = tmp_path / "site" / "sb3_course" / "hyperparams" / "reinforce.yml"
    assert [Path(line) for line in proc.stdout.split()] == [packaged, packaged]


def test_shipped_conf_file_is_ours_or_the_zoos():
    import rl_zoo3

    from sb3_course.launcher.zoo import default_conf_file, shipped_conf_file

    assert shipped_conf_file("reinforce") == default_conf_file("reinforce")
    zoo_dqn = shipped_conf_file("dqn")
    assert zoo_dqn.is_file() and zoo_dqn.parent == Path(rl_zoo3.__file__).parent / "hyperparams"
    assert "CartPole-v1" in yaml.safe_load(zoo_dqn.read_text())
