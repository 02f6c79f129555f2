"""
Files from strangers: ``sb3_course.safe_load`` loads SB3-family zips without un-pickling anything (and refuses, naming
the key, what only un-pickling could rebuild), ``.pkl`` replay buffers are read only with ``allow_pickle=True``, a
loaded FQI opens no file its zip names, and the launcher loads zips safely unless ``--trust-pickle``. The payloads are
real: a pickled entry that creates a marker file when un-pickled (``test_the_payload_runs_when_unpickled``).
"""

import base64
import contextlib
import json
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import identity_env, identity_fqi, make_model, output, run_module
from stable_baselines3 import DQN, PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_course import FQI, REINFORCE, QLearning, safe_load
from sb3_course.cli import _with_allow_pickle, main
from sb3_course.common.safe_load import UnsafeFileError, read_data
from sb3_course.common.transitions import Transitions
from sb3_course.offline.datasets import load_dataset, minari_to_replay_buffer


class Payload:
    """Un-pickled, it creates the file ``marker`` (what a stranger's pickle could do: run anything)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return open, (self.marker, "w")


def poison(source: Path, target: Path, marker: Path, keys: list[str] | None = None, **plain: Any) -> Path:
    """
    Copy the zip ``source`` to ``target`` with the payload in place of the pickle of its entries ``keys`` (default:
    every pickled entry), their plain JSON fields kept; ``plain`` entries are added to its ``data`` as they are.
    """
    data = read_data(source)
    encoded = base64.b64encode(cloudpickle.dumps(Payload(marker))).decode()
    for key, entry in data.items():
        if isinstance(entry, dict) and ":serialized:" in entry and (keys is None or key in keys):
            entry[":serialized:"] = encoded
    data.update(plain)
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as out:
        for name in archive.namelist():
            out.writestr(name, json.dumps(data) if name == "data" else archive.read(name))
    return target


def saved(model: BaseAlgorithm, path: Path) -> Path:
    model.save(path)
    return path


def assert_same_parameters(loaded: BaseAlgorithm, expected: BaseAlgorithm) -> None:
    state, expected_state = loaded.policy.state_dict(), expected.policy.state_dict()
    assert state.keys() == expected_state.keys()
    for key, tensor in expected_state.items():
        assert th.equal(state[key].cpu(), tensor.cpu()), key


def observations(space: spaces.Space, n: int = 16) -> Any:
    space.seed(0)
    samples = [space.sample() for _ in range(n)]
    if isinstance(space, spaces.Dict):
        return {key: np.stack([sample[key] for sample in samples]) for key in space.spaces}
    return np.stack(samples)


def greedy_actions(model: BaseAlgorithm, obs: Any) -> np.ndarray:
    th.manual_seed(0)  # FQI's CEM (Box actions) draws from torch's global generator
    return model.predict(obs, deterministic=True)[0]


def image_env() -> gym.Env:
    return FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)


# what each zip was saved by: stock SB3 (trained a few steps, so that its run state is saved too) and ours
MODELS = {
    "ppo": lambda: PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, n_epochs=1, policy_kwargs=dict(net_arch=[8])),
    "dqn": lambda: DQN("MlpPolicy", "CartPole-v1", learning_starts=10, buffer_size=100, policy_kwargs=dict(net_arch=[8])),
    "sac": lambda: SAC(
        "MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8, buffer_size=100, policy_kwargs=dict(net_arch=[8])
    ),
    "dqn-image": lambda: DQN(
        "CnnPolicy", image_env(), buffer_size=10, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8))
    ),
    "reinforce": lambda: make_model(REINFORCE),
    "fqi": lambda: make_model(FQI),
    "fqi-box": lambda: make_model(FQI, "Pendulum-v1", train_freq=50),
    "qlearning": lambda: make_model(QLearning),
}
CLASSES = {"ppo": PPO, "dqn": DQN, "sac": SAC, "dqn-image": DQN, "reinforce": REINFORCE, "fqi": FQI, "fqi-box": FQI}


@pytest.mark.parametrize("name", list(MODELS))
def test_safe_load_predicts_as_load_and_unpickles_nothing(tmp_path: Path, name: str) -> None:
    """Every pickled entry replaced by the payload: safe_load still loads the model, the same as load, and runs none."""
    model = MODELS[name]()
    model.learn(60)
    clean = saved(model, tmp_path / "model.zip")
    marker = tmp_path / "marker"
    poisoned = poison(clean, tmp_path / "poisoned.zip", marker)
    algo_class = CLASSES.get(name, QLearning)
    # off-policy zips keep train_freq only as a pickle: safe_load says it takes the default
    stores_train_freq = name.startswith(("dqn", "sac", "fqi"))
    with pytest.warns(UserWarning, match="train_freq only as a pickle") if stores_train_freq else contextlib.nullcontext():
        loaded = safe_load(poisoned, device="cpu", algo=None if name != "qlearning" else "qlearning")
    assert not marker.exists()
    assert type(loaded) is algo_class
    reference = algo_class.load(clean, device="cpu")
    assert_same_parameters(loaded, reference)
    assert loaded.observation_space == reference.observation_space and loaded.action_space == reference.action_space
    obs = observations(reference.observation_space)
    np.testing.assert_array_equal(greedy_actions(loaded, obs), greedy_actions(reference, obs))
    assert loaded.num_timesteps == reference.num_timesteps and loaded.learning_rate == reference.learning_rate
    assert loaded.lr_schedule(0.3) == reference.lr_schedule(0.3)


def test_the_payload_runs_when_unpickled(tmp_path: Path) -> None:
    """The payload is live: SB3's own load of the poisoned zip creates the marker (so its absence above means something)."""
    marker = tmp_path / "marker"
    poisoned = poison(saved(MODELS["ppo"](), tmp_path / "ppo.zip"), tmp_path / "poisoned.zip", marker, ["policy_class"])
    with contextlib.suppress(Exception):
        PPO.load(poisoned, device="cpu")
    assert marker.exists()


def test_safe_load_finds_the_algorithm(tmp_path: Path) -> None:
    ppo = saved(MODELS["ppo"](), tmp_path / "ppo.zip")
    assert type(safe_load(ppo, device="cpu")) is PPO
    assert type(safe_load(tmp_path / "ppo", device="cpu", algo="PPO")) is PPO  # .zip may be left out, as with load
    table = saved(MODELS["qlearning"](), tmp_path / "table.zip")
    # the three tabular methods save the same fields: the caller says which
    with pytest.raises(ValueError, match="pass algo="):
        safe_load(table)
    assert type(safe_load(table, algo="expected_sarsa")).__name__ == "ExpectedSARSA"
    with pytest.raises(ValueError, match="Unknown algorithm 'nosuch'"):
        safe_load(table, algo="nosuch")
    with pytest.raises(ValueError, match="No saved model"):
        safe_load(tmp_path / "missing.zip")


class MyExtractor(BaseFeaturesExtractor):
    def __init__(self, observation_space: spaces.Space):
        super().__init__(observation_space, 4)
        self.linear = nn.Linear(4, 4)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(observations)


class MyPolicy(ActorCriticPolicy):
    def extract_features(self, obs: Any, features_extractor: Any = None) -> Any:
        return super().extract_features(obs, features_extractor)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        (dict(policy=MyPolicy), "policy_class"),
        (dict(policy_kwargs=dict(features_extractor_class=MyExtractor)), "policy_kwargs.features_extractor_class"),
        (dict(learning_rate=lambda progress: 1e-3 * progress), "learning_rate"),
        (dict(clip_range=lambda progress: 0.2), "clip_range"),
    ],
)
def test_refused_with_the_key_named(tmp_path: Path, kwargs: dict[str, Any], key: str) -> None:
    """A custom policy class, a custom features extractor, a schedule that exists only as a function: refused, unrun."""
    model = PPO(**{"policy": "MlpPolicy", "env": "CartPole-v1", "n_steps": 32, "batch_size": 32, **kwargs})  # type: ignore[arg-type]
    marker = tmp_path / "marker"
    poisoned = poison(saved(model, tmp_path / "model.zip"), tmp_path / "poisoned.zip", marker)
    with pytest.raises(UnsafeFileError, match=f"entry '{key}'"):
        safe_load(poisoned, algo="ppo")
    assert not marker.exists()
    if key in ("learning_rate", "clip_range"):
        # what the caller gives replaces the entry, as with load's custom_objects
        loaded: Any = safe_load(poisoned, algo="ppo", custom_objects={key: 0.0})
        assert not marker.exists() and loaded.clip_range(1.0) == (0.0 if key == "clip_range" else 0.2)


def test_spaces_from_the_env_when_the_zip_cannot_tell(tmp_path: Path) -> None:
    env = SimpleMultiObsEnv(random_start=False)
    path = saved(PPO("MultiInputPolicy", env, n_steps=16, batch_size=16), tmp_path / "dict.zip")
    with pytest.raises(UnsafeFileError, match=r"entry 'observation_space'.*pass env="):
        safe_load(path, algo="ppo")
    loaded = safe_load(path, env=env, algo="ppo")
    assert loaded.observation_space == PPO.load(path).observation_space
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        safe_load(saved(MODELS["ppo"](), tmp_path / "ppo.zip"), env=gym.make("MountainCar-v0"), algo="ppo")


def test_safe_load_takes_no_path_nor_trust_from_the_zip(tmp_path: Path) -> None:
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, tensorboard_log=str(tmp_path / "runs"))
    path = saved(model, tmp_path / "ppo.zip")
    assert safe_load(path).tensorboard_log is None
    assert safe_load(path, tensorboard_log=str(tmp_path / "mine")).tensorboard_log == str(tmp_path / "mine")
    # a zip's data cannot shadow a method of the model
    crafted = poison(path, tmp_path / "crafted.zip", tmp_path / "marker", [], predict=1, _setup_model=2)
    loaded = safe_load(crafted)
    assert callable(loaded.predict) and not (tmp_path / "marker").exists()


# ---- replay buffers and the files an FQI zip names ------------------------------------------------------------------


def payload_pickle(path: Path, marker: Path) -> Path:
    with open(path, "wb") as file:
        pickle.dump(Payload(marker), file)
    return path


def test_pickled_buffers_only_with_allow_pickle(tmp_path: Path) -> None:
    env = identity_env("discrete", 20)
    marker = tmp_path / "marker"
    path = str(payload_pickle(tmp_path / "buffer.pkl", marker))
    with pytest.raises(UnsafeFileError, match=r"convert-buffer .*buffer\.pkl --dataset-id ID.*allow_pickle=True"):
        load_dataset(path, env.observation_space, env.action_space)
    with pytest.raises(UnsafeFileError, match="allow_pickle=True"):
        identity_fqi("discrete", dataset=path)
    assert not marker.exists()
    # the opt-in un-pickles it (and the payload runs)
    with pytest.raises(ValueError, match="not a SB3 ReplayBuffer"):
        load_dataset(path, env.observation_space, env.action_space, allow_pickle=True)
    assert marker.exists()


def test_a_loaded_fqi_opens_no_dataset_named_in_its_zip(tmp_path: Path) -> None:
    online = identity_fqi("discrete", buffer_size=100, collection_policy="random")
    online.learn(100)
    online.save_replay_buffer(tmp_path / "dataset.pkl")
    dataset = str(tmp_path / "dataset.pkl")
    model = identity_fqi("discrete", dataset=dataset, allow_pickle=True)
    model.learn(10)
    path = saved(model, tmp_path / "offline.zip")
    assert "allow_pickle" not in read_data(path)
    # a stranger's zip: its dataset is now a payload, and it claims to be trusted
    marker = tmp_path / "marker"
    payload_pickle(tmp_path / "dataset.pkl", marker)
    crafted = poison(path, tmp_path / "crafted.zip", marker, [], allow_pickle=True, _files_named_in_zip=[])
    for load in (FQI.load, safe_load):
        loaded: Any = load(crafted, env=identity_env("discrete", 20), device="cpu")
        assert loaded.dataset == dataset and loaded.allow_pickle is False
        with pytest.raises(ValueError, match=r"opens no file named inside its zip.*FQI.load\(path, dataset="):
            loaded.learn(10, reset_num_timesteps=False)
        assert not marker.exists()
    # given again by the caller, it is read
    online.save_replay_buffer(tmp_path / "dataset.pkl")
    loaded = FQI.load(path, env=identity_env("discrete", 20), device="cpu", dataset=dataset, allow_pickle=True)
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.replay_buffer.size() == 100 and loaded.num_timesteps == 20


def test_a_loaded_fqi_opens_no_collection_model_named_in_its_zip(tmp_path: Path) -> None:
    collector = saved(DQN("MlpPolicy", identity_env("discrete", 20), policy_kwargs=dict(net_arch=[8])), tmp_path / "dqn.zip")
    model = identity_fqi("discrete", collection_policy=str(collector))
    model.learn(40)
    path = saved(model, tmp_path / "model.zip")
    marker = tmp_path / "marker"
    shutil.copy(poison(collector, tmp_path / "poisoned.zip", marker), collector)
    for load in (FQI.load, safe_load):
        loaded = load(path, env=identity_env("discrete", 20), device="cpu")
        with pytest.raises(ValueError, match=r"names the collection_policy .*FQI.load\(path, collection_policy="):
            loaded.learn(40, reset_num_timesteps=False)
    assert not marker.exists()


# ---- the launcher ---------------------------------------------------------------------------------------------------


def zoo_folder(root: Path, zip_path: Path) -> Path:
    """A zoo log folder holding ``zip_path`` as experiment 1 of ppo on CartPole-v1."""
    folder = root / "logs" / "ppo" / "CartPole-v1_1"
    folder.mkdir(parents=True)
    shutil.copy(zip_path, folder / "CartPole-v1.zip")
    return root / "logs"


ENJOY = ["enjoy", "--algo", "ppo", "--env", "CartPole-v1", "--exp-id", "1", "--no-render", "-n", "20"]


def test_enjoy_refuses_a_payload_zip(tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    model = PPO(
        "MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, policy_kwargs=dict(features_extractor_class=MyExtractor)
    )
    poisoned = poison(saved(model, tmp_path / "ppo.zip"), tmp_path / "poisoned.zip", marker)
    logs = zoo_folder(tmp_path, poisoned)
    proc = run_module(*ENJOY, "-f", str(logs), cwd=tmp_path)
    assert proc.returncode == 2, output(proc)
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("sb3-course enjoy: error: Refusing") and "policy_kwargs.features_extractor_class" in last
    assert "--trust-pickle" in last
    assert not marker.exists()
    # --trust-pickle: the zoo's own load, which un-pickles the zip (and runs the payload)
    with contextlib.suppress(BaseException):
        main([*ENJOY, "-f", str(logs), "--trust-pickle"])
    assert marker.exists()


def test_enjoy_loads_a_stock_zip_safely(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    logs = zoo_folder(tmp_path, saved(MODELS["ppo"](), tmp_path / "ppo.zip"))
    unpickled = []
    monkeypatch.setattr(cloudpickle, "loads", lambda *args, **kwargs: unpickled.append(args))
    main([*ENJOY, "-f", str(logs)])
    assert not unpickled


def test_collect_refuses_a_payload_zip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    marker = tmp_path / "marker"
    poisoned = poison(
        saved(PPO(MyPolicy, "CartPole-v1", n_steps=32, batch_size=32), tmp_path / "ppo.zip"), tmp_path / "p.zip", marker
    )
    with pytest.raises(SystemExit) as excinfo:
        main(
            [
                "collect",
                "--env",
                "CartPole-v1",
                "--model",
                str(poisoned),
                "--algo",
                "ppo",
                "--n-steps",
                "10",
                "--dataset-id",
                "test/x-v0",
            ]
        )
    assert excinfo.value.code == 2
    assert "entry 'policy_class'" in capsys.readouterr().err and not marker.exists()


def test_allow_pickle_option_of_train() -> None:
    assert _with_allow_pickle("p", ["--algo", "fqi", "--env", "E"]) == ["--algo", "fqi", "--env", "E"]
    assert _with_allow_pickle("p", ["--algo", "fqi", "--allow-pickle"]) == [
        "--algo",
        "fqi",
        "--hyperparams",
        "allow_pickle:True",
    ]
    given = ["--algo", "fqi", "-params", "dataset:'b.pkl'", "--allow-pickle", "-n", "5"]
    assert _with_allow_pickle("p", given) == ["--algo", "fqi", "-params", "allow_pickle:True", "dataset:'b.pkl'", "-n", "5"]
    with pytest.raises(SystemExit):
        _with_allow_pickle("p", ["--algo", "ppo", "--allow-pickle"])


def test_convert_buffer_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    """A pickled buffer (two envs, wrapped around) turned into a Minari dataset: the same transitions; FQI learns from it."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    online = FQI("MlpPolicy", env, buffer_size=150, collection_policy="random", train_freq=200, device="cpu", seed=0)
    online.learn(200)
    buffer = online.replay_buffer
    assert buffer.full and buffer.pos > 0 and buffer.size() * buffer.n_envs == 150
    online.save_replay_buffer(tmp_path / "buffer.pkl")
    main(["convert-buffer", str(tmp_path / "buffer.pkl"), "--dataset-id", "test/converted-v0", "--env", "CartPole-v1"])
    assert "Converted 150 transitions" in capsys.readouterr().out
    converted = minari_to_replay_buffer("test/converted-v0", buffer.observation_space, buffer.action_space)

    def rows(replay: Any) -> list[tuple[Any, ...]]:
        data = Transitions.from_replay_buffer(replay)
        columns = (data.observations, data.actions, data.rewards, data.next_observations, data.terminated)
        return sorted(tuple(np.ravel(column[i]).tolist() for column in columns) for i in range(len(data)))  # type: ignore[index]

    assert rows(converted) == rows(buffer)
    offline = FQI(
        "MlpPolicy", gym.make("CartPole-v1"), dataset="test/converted-v0", gradient_steps=5, batch_size=16, device="cpu"
    )
    offline.learn(10)
    assert offline.num_timesteps == 10 and offline.replay_buffer.size() == 150
    with pytest.raises(SystemExit):
        main(["convert-buffer", str(tmp_path / "buffer.pkl"), "--dataset-id", "test/converted-v0"])  # exists already
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["convert-buffer", "--help"])
    assert "UN-PICKLES" in capsys.readouterr().out
