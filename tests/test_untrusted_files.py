"""
Files from strangers: ``sb3_course.safe_load`` loads SB3-family zips without un-pickling anything (and refuses, naming
the key, what only un-pickling could rebuild), ``.pkl`` replay buffers are read only with ``allow_pickle=True``, a
loaded FQI opens no file its zip names, and the launcher loads zips safely unless ``--trust-pickle``. The payloads are
real: a pickled entry that creates a marker file when un-pickled (``test_the_payload_runs_when_unpickled``).
"""

import base64
import contextlib
import io
import json
import pickle
import re
import shutil
import warnings
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym
import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from helpers.algos import make_model
from helpers.identity import identity_env, identity_fqi
from helpers.launcher import output, run_module
from hypothesis import given
from hypothesis import strategies as st
from stable_baselines3 import A2C, DQN, PPO, SAC, HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.save_util import data_to_json
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

from sb3_course import FQI, REINFORCE, QLearning, safe_load
from sb3_course.common.safe_files import (
    RestrictedUnpickler,
    load_replay_buffer_pkl,
    load_vec_normalize,
    read_zoo_yaml,
    saved_hyperparams,
)
from sb3_course.common.safe_load import UnsafeFileError, read_data
from sb3_course.common.saved_fields import plain_space
from sb3_course.common.transitions import Transitions
from sb3_course.launcher import main
from sb3_course.launcher.commands.zoo_commands import _with_allow_pickle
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


class DictCartPole(gym.ObservationWrapper):
    """
    CartPole-v1 with Dict observations whose keys are out of sorted order (the policy reads them in their order);
    ``wide`` adds a key of 1001 values with distinct bounds, which numpy summarises in the space's ``repr``.
    """

    def __init__(self, wide: bool = False, render_mode: str | None = None):
        super().__init__(gym.make("CartPole-v1", render_mode=render_mode))
        low, high = self.env.observation_space.low, self.env.observation_space.high  # type: ignore[attr-defined]
        parts = [("pole", spaces.Box(low[2:], high[2:])), ("cart", spaces.Box(low[:2], high[:2]))]
        self.wide = np.arange(1, 1002, dtype=np.float32) if wide else None
        if self.wide is not None:
            parts.append(("wide", spaces.Box(-self.wide, self.wide)))
        self.observation_space = spaces.Dict(parts)

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        obs = {"pole": observation[2:], "cart": observation[:2]}
        return obs if self.wide is None else {**obs, "wide": np.zeros_like(self.wide)}


if "DictCartPole-v1" not in gym.registry:
    gym.register("DictCartPole-v1", entry_point=f"{__name__}:DictCartPole")

# models of each kind the launcher plays on Dict observations, trained a few steps on DictCartPole
DICT_MODELS: dict[str, Callable[[gym.Env], BaseAlgorithm]] = {
    "a2c": lambda env: A2C("MultiInputPolicy", env, n_steps=8, policy_kwargs=dict(net_arch=[8])),
    "dqn": lambda env: DQN("MultiInputPolicy", env, learning_starts=10, buffer_size=100, policy_kwargs=dict(net_arch=[8])),
    "reinforce": lambda env: make_model(REINFORCE, env),
    "fqi": lambda env: make_model(FQI, env),
}


@pytest.mark.parametrize("name", list(DICT_MODELS))
def test_dict_observations_rebuilt_from_the_zip(tmp_path: Path, name: str) -> None:
    """A model saved on Dict observations loads with no env, every pickle a payload: its spaces, keys in order, as load's."""
    model = DICT_MODELS[name](DictCartPole())
    model.learn(50)
    clean = saved(model, tmp_path / "model.zip")
    marker = tmp_path / "marker"
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".* only as a pickle")
        loaded = safe_load(poison(clean, tmp_path / "poisoned.zip", marker), device="cpu", algo=type(model))
    assert not marker.exists()
    reference = type(model).load(clean, device="cpu")
    assert loaded.observation_space == reference.observation_space and loaded.action_space == reference.action_space
    assert list(loaded.observation_space.spaces) == ["pole", "cart"]  # type: ignore[attr-defined]
    assert_same_parameters(loaded, reference)
    obs = observations(reference.observation_space)
    np.testing.assert_array_equal(greedy_actions(loaded, obs), greedy_actions(reference, obs))


def test_spaces_from_the_env_when_the_zip_cannot_tell(tmp_path: Path) -> None:
    """Bounds numpy summarised in the zip (``[-1. -2. ... -1001.]``): refused, naming the entry; read from a given env."""
    env = DictCartPole(wide=True)
    path = saved(PPO("MultiInputPolicy", env, n_steps=16, batch_size=16), tmp_path / "dict.zip")
    with pytest.raises(UnsafeFileError, match=r"entry 'observation_space' holds sub-spaces that hold bounds numpy summ"):
        safe_load(path, algo="ppo")
    loaded = safe_load(path, env=env, algo="ppo")
    assert loaded.observation_space == PPO.load(path).observation_space
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        safe_load(saved(MODELS["ppo"](), tmp_path / "ppo.zip"), env=gym.make("MountainCar-v0"), algo="ppo")


# the dtypes of generated Boxes, with the values their bounds take
BOUNDS: dict[type, st.SearchStrategy[Any]] = {
    np.float32: st.floats(-1e6, 1e6, width=32),
    np.float64: st.floats(-1e6, 1e6),
    np.int32: st.integers(-1000, 1000),
    np.uint8: st.integers(0, 255),
}


def box_spaces() -> st.SearchStrategy[spaces.Box]:
    """Boxes of up to 3 dimensions, float or integer, bounds all the same or each its own (within their dtype)."""

    @st.composite
    def box(draw: st.DrawFn) -> spaces.Box:
        dtype_class = draw(st.sampled_from(list(BOUNDS)))
        dtype, elements = np.dtype(dtype_class), BOUNDS[dtype_class]
        shape = tuple(draw(st.lists(st.integers(1, 3), max_size=3)))
        uniform = draw(st.booleans())
        first, second = (draw(hnp.arrays(dtype, () if uniform else shape, elements=elements)) for _ in range(2))
        low, high = np.minimum(first, second), np.maximum(first, second)
        if dtype.kind == "f" and draw(st.booleans()):
            low, high = np.full_like(low, -np.inf), np.full_like(high, np.inf)
        return spaces.Box(np.broadcast_to(low, shape), np.broadcast_to(high, shape), shape, dtype)  # type: ignore[arg-type]

    return box()


leaf_spaces = st.one_of(
    box_spaces(),
    st.builds(spaces.Discrete, st.integers(1, 10), start=st.integers(-5, 5), dtype=st.sampled_from([np.int64, np.int32])),
    st.builds(
        lambda nvec, start: spaces.MultiDiscrete(nvec, start=np.resize(np.array(start), np.shape(nvec))),
        st.sampled_from([[3], [2, 4], [[2, 3], [4, 5]]]),
        st.lists(st.integers(-3, 3), min_size=4, max_size=4),
    ),
    st.builds(spaces.MultiBinary, st.integers(1, 5) | st.tuples(st.integers(1, 3), st.integers(1, 3))),
)
# Dict / Tuple spaces of those, nested; Dict keys any text, kept in the order given
composite_spaces = st.recursive(
    leaf_spaces,
    lambda children: (
        st.builds(spaces.Tuple, st.lists(children, max_size=3))
        | st.builds(
            spaces.Dict, st.lists(st.tuples(st.text(max_size=6), children), max_size=3, unique_by=lambda item: item[0])
        )
    ),
    max_leaves=6,
).filter(lambda space: isinstance(space, (spaces.Dict, spaces.Tuple)))


def saved_entry(space: spaces.Space) -> dict[str, Any]:
    """:return: the ``data`` entry SB3 writes for ``space`` (its pickle, its plain fields)"""
    return json.loads(data_to_json({"observation_space": space}))["observation_space"]


@given(composite_spaces)
def test_composite_spaces_rebuilt_from_their_plain_fields(space: spaces.Space) -> None:
    """Dict / Tuple spaces, nested, read back from what SB3 writes beside their pickle: equal, keys in the same order."""
    rebuilt = plain_space(Path("model.zip"), "observation_space", saved_entry(space))
    assert rebuilt == space
    assert repr(rebuilt) == repr(space)  # (also the order of each Dict's keys, which == ignores)


@given(composite_spaces, st.lists(st.tuples(st.integers(0, 10**4), st.sampled_from(["insert", "delete", "replace"]),
                                           st.sampled_from(list("()[]{},:='\" \\.-+e0123456789inafxBoxDictTuple_"))),
                                 min_size=1, max_size=4))  # fmt: skip
def test_edited_composite_spaces_load_or_are_refused(space: spaces.Space, edits: list[tuple[int, str, str]]) -> None:
    """The sub-spaces' text edited at random: a space, or refused naming the entry (never another error)."""
    entry = saved_entry(space)
    text = str(entry["spaces"])
    for at, edit, char in edits:
        at %= len(text) + 1
        text = text[:at] + (char if edit != "delete" else "") + text[at + (edit != "insert") :]
    entry["spaces"] = text
    try:
        rebuilt = plain_space(Path("model.zip"), "observation_space", entry)
    except UnsafeFileError as error:
        assert "Refusing 'model.zip': its entry 'observation_space' holds sub-spaces that" in str(error)
    else:
        assert isinstance(rebuilt, type(space))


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


@pytest.mark.parametrize("command", ["enjoy", "record-video"])
def test_a_dict_observation_model_plays(tmp_path: Path, capsys: Any, monkeypatch: pytest.MonkeyPatch, command: str) -> None:
    """A zoo folder of a model trained on Dict observations plays, un-pickling nothing (enjoy gives no env to load)."""
    model = DICT_MODELS["a2c"](DictCartPole())
    model.learn(16)
    folder = tmp_path / "logs" / "a2c" / "DictCartPole-v1_1"
    folder.mkdir(parents=True)
    model.save(folder / "DictCartPole-v1.zip")
    for module, name in ((pickle, "load"), (pickle, "loads"), (cloudpickle, "loads")):
        monkeypatch.setattr(module, name, never)
    out = ["-o", str(tmp_path / "videos"), "-n", "20"] if command == "record-video" else ["--no-render", "-n", "100"]
    main([command, "--algo", "a2c", "--env", "DictCartPole-v1", "-f", str(tmp_path / "logs"), "--exp-id", "1", *out])
    if command == "enjoy":
        assert "Episode Reward:" in capsys.readouterr().out
    else:
        assert len(list((tmp_path / "videos").glob("*.mp4"))) == 1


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


# ---- the files beside a model in a zoo log folder ---------------------------------------------------------------------
# (config.yml / args.yml, vecnormalize.pkl, replay_buffer.pkl: read without running anything unless --trust-pickle)

TINY_PPO = ["n_envs:1", "n_steps:32", "batch_size:32", "n_epochs:1", "policy_kwargs:dict(net_arch=[8])"]


def zoo_train(logs: Path, algo: str, *args: str) -> Path:
    """A real tiny ``sb3-course train`` into ``logs``: :return: its run folder ``logs/ALGO/CartPole-v1_1``"""
    main(["train", "--algo", algo, "--env", "CartPole-v1", "-f", str(logs), "--eval-freq", "-1", "--seed", "0", *args])
    return logs / algo / "CartPole-v1_1"


@pytest.fixture(scope="module")
def normalized_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run folder of a tiny PPO trained with ``normalize: true`` (config.yml, args.yml, vecnormalize.pkl)."""
    return zoo_train(tmp_path_factory.mktemp("trained") / "logs", "ppo", "-n", "32", "-params", *TINY_PPO, "normalize:True")


def copied(run: Path, tmp_path: Path) -> Path:
    """:return: the ``logs`` folder of a copy of ``run`` (each test spoils its own)"""
    shutil.copytree(run, tmp_path / "logs" / run.parent.name / run.name)
    return tmp_path / "logs"


def play(command: str, logs: Path, tmp_path: Path, *args: str) -> list[str]:
    """``sb3-course enjoy`` / ``record-video`` of experiment 1 of ppo in ``logs``: :return: the arguments"""
    out = ["-o", str(tmp_path / "videos")] if command == "record-video" else ["--no-render"]
    main([command, "--algo", "ppo", "--env", "CartPole-v1", "-f", str(logs), "--exp-id", "1", "-n", "20", *out, *args])
    return [command, *args]


def add_entry(yml: Path, key: str, value: str) -> None:
    """Add ``key: value`` (YAML text) to a zoo ``config.yml`` / ``args.yml``, a dump of an ``OrderedDict``."""
    yml.write_text(yml.read_text() + f"  - - {key}\n    - {value}\n")


def set_entry(yml: Path, key: str, value: str) -> None:
    lines = yml.read_text().splitlines()
    at = lines.index(f"  - - {key}")
    yml.write_text("\n".join([*lines[: at + 1], f"    - {value}", *lines[at + 2 :]]) + "\n")


def refused(capsys: pytest.CaptureFixture, call: Callable[[], Any]) -> str:
    """:return: the one-line error of the launcher ``call`` (exit status 2)"""
    with pytest.raises(SystemExit) as exit_info:
        call()
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines and not any("Traceback" in line for line in lines)
    return lines[-1]


@pytest.mark.parametrize("command", ["enjoy", "record-video"])
@pytest.mark.parametrize(
    "file, spoil, named",
    [
        ("config.yml", lambda yml, cmd: add_entry(yml, "n_stack", f'!!python/object/apply:os.system ["{cmd}"]'),
         "'!!python/object/apply:os.system'"),
        ("args.yml", lambda yml, cmd: add_entry(yml, "zoo", f'!!python/object/apply:subprocess.call [["sh", "-c", "{cmd}"]]'),
         "'!!python/object/apply:subprocess.call'"),
        # the zoo eval()s a string `normalize`
        ("config.yml", lambda yml, cmd: set_entry(yml, "normalize", f"\"__import__('os').system('{cmd}')\""), "'normalize'"),
    ],
)  # fmt: skip
def test_a_payload_yml_runs_nothing(
    normalized_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str, file: str, spoil: Any, named: str
) -> None:
    logs = copied(normalized_run, tmp_path)
    marker = tmp_path / "marker"
    yml = logs / "ppo" / "CartPole-v1_1" / "CartPole-v1" / file
    spoil(yml, f"touch {marker}")
    line = refused(capsys, lambda: play(command, logs, tmp_path))
    assert not marker.exists()
    assert f"sb3-course {command}: error: Refusing {str(yml)!r}" in line and named in line and "--trust-pickle" in line
    # --trust-pickle: the zoo's own reading, which runs it
    with contextlib.suppress(BaseException):
        play(command, logs, tmp_path, "--trust-pickle")
    assert marker.exists()


@pytest.mark.parametrize("command", ["enjoy", "record-video"])
def test_a_payload_vecnormalize_pkl_runs_nothing(
    normalized_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str
) -> None:
    logs = copied(normalized_run, tmp_path)
    marker, pkl = tmp_path / "marker", logs / "ppo" / "CartPole-v1_1" / "CartPole-v1" / "vecnormalize.pkl"
    payload_pickle(pkl, marker)
    line = refused(capsys, lambda: play(command, logs, tmp_path))
    assert f"Refusing {str(pkl)!r}: it un-pickles io.open" in line and "--trust-pickle" in line
    assert not marker.exists()
    with contextlib.suppress(BaseException):
        play(command, logs, tmp_path, "--trust-pickle")
    assert marker.exists()


def never(*args: Any, **kwargs: Any) -> None:
    raise AssertionError("un-pickled")


@pytest.mark.parametrize("command", ["enjoy", "record-video"])
def test_an_untouched_folder_plays_unpickling_nothing(
    normalized_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch, command: str
) -> None:
    logs = copied(normalized_run, tmp_path)
    for module, name in ((pickle, "load"), (pickle, "loads"), (cloudpickle, "loads")):
        monkeypatch.setattr(module, name, never)
    play(command, logs, tmp_path)
    out = capsys.readouterr().out
    assert "Loading running average\nwith params: {'norm_obs': True, 'norm_reward': False}" in out
    if command == "enjoy":
        assert "Mean reward:" in out
    else:
        assert len(list((tmp_path / "videos").glob("*.mp4"))) == 1


def test_vecnormalize_pkl_sets_no_class_attribute(normalized_run: Path) -> None:
    """A pickle that BUILDs a class it may name (setting its methods) is refused, and the class is left as it was."""
    update = RunningMeanStd.update
    crafted = b"cstable_baselines3.common.running_mean_std\nRunningMeanStd\nN}Vupdate\nI1\ns\x86b."
    with pytest.raises(UnsafeFileError, match="sets attributes of RunningMeanStd"):
        RestrictedUnpickler(io.BytesIO(crafted), "x.pkl", {("stable_baselines3.common.running_mean_std", "RunningMeanStd"):
                            RunningMeanStd}, "a VecNormalize", "").load_checked((VecNormalize,))  # fmt: skip
    assert RunningMeanStd.update is update
    env = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    saved = load_vec_normalize(str(normalized_run / "CartPole-v1" / "vecnormalize.pkl"), env)
    with open(normalized_run / "CartPole-v1" / "vecnormalize.pkl", "rb") as file:  # our own file
        reference = pickle.load(file)
    assert isinstance(saved.obs_rms, RunningMeanStd)
    np.testing.assert_array_equal(saved.obs_rms.mean, reference.obs_rms.mean)
    assert saved.venv is env and saved.gamma == reference.gamma and saved.observation_space == reference.observation_space


@pytest.mark.parametrize(
    "text, named",
    [
        ("env_wrapper: builtins.print", "'env_wrapper' names 'builtins.print'"),
        ("env_wrapper: [{gymnasium.wrappers.TimeLimit: 3}]", "'env_wrapper' names 'gymnasium.wrappers.TimeLimit' with 3"),
        ("vec_env_wrapper: os.system", "'vec_env_wrapper' names 'os.system'"),
        ("policy: !!python/name:os.system ''", "'!!python/name:os.system'"),
        ("policy: !!python/module:os ''", "'!!python/module:os'"),
        ("policy: !custom 1", "'!custom'"),
        ("normalize: \"dict(norm_obs=open('x'))\"", "'normalize'"),
    ],
)
def test_config_yml_refused_naming_the_entry(tmp_path: Path, text: str, named: str) -> None:
    (tmp_path / "config.yml").write_text(text + "\n")
    with pytest.raises(UnsafeFileError, match=re.escape(named)):
        saved_hyperparams(str(tmp_path))


def test_config_yml_as_the_zoo_writes_it(normalized_run: Path, tmp_path: Path) -> None:
    """What the zoo's yaml.dump writes reads back as with yaml.UnsafeLoader: OrderedDict, tuples, torch classes."""
    saved = OrderedDict(policy="MlpPolicy", train_freq=(4, "step"), policy_kwargs=dict(activation_fn=nn.ReLU, net_arch=[8]),
                        replay_buffer_class=HerReplayBuffer, normalize="dict(norm_obs=True, norm_reward=False)",
                        env_wrapper=[{"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 10}}])  # fmt: skip
    (tmp_path / "config.yml").write_text(yaml.dump(saved))
    hyperparams, _ = saved_hyperparams(str(tmp_path), test_mode=True)
    assert hyperparams == {**saved, "normalize_kwargs": {"norm_obs": True, "norm_reward": False}}
    for name in ("config.yml", "args.yml"):
        path = normalized_run / "CartPole-v1" / name
        with open(path) as file:
            assert read_zoo_yaml(path) == yaml.load(file, Loader=yaml.UnsafeLoader)  # our own file


# ---- sb3-course train -i (--resume): the zip, replay_buffer.pkl, vecnormalize.pkl ----------------------------------

TINY_DQN = ["n_envs:1", "buffer_size:200", "learning_starts:16", "train_freq:4", "policy_kwargs:dict(net_arch=[8])"]


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny DQN run with its replay_buffer.pkl and vecnormalize.pkl (normalize: true)."""
    logs = tmp_path_factory.mktemp("dqn") / "logs"
    return zoo_train(logs, "dqn", "-n", "64", "--save-replay-buffer", "-params", *TINY_DQN, "normalize:True")


def resume(run: Path, *args: str) -> None:
    zoo_train(run.parents[1], "dqn", "-n", "32", "-i", str(run / "CartPole-v1.zip"), "--resume", "-params", *TINY_DQN,
              "normalize:True", *args)  # fmt: skip


def test_resume_reads_an_untouched_folder_unpickling_nothing(
    dqn_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = copied(dqn_run, tmp_path) / "dqn" / "CartPole-v1_1"
    for module, name in ((pickle, "load"), (pickle, "loads"), (cloudpickle, "loads")):
        monkeypatch.setattr(module, name, never)
    resume(run)
    monkeypatch.undo()
    assert "Resuming at num_timesteps=64 for 32 more steps" in capsys.readouterr().out
    with open(run / "replay_buffer.pkl", "rb") as file:  # saved again by the resumed run (our own file)
        assert pickle.load(file).size() == 96
    assert DQN.load(run / "CartPole-v1.zip").num_timesteps == 96


@pytest.mark.parametrize("file", ["replay_buffer.pkl", "CartPole-v1/vecnormalize.pkl"])
def test_resume_refuses_a_payload_pkl(dqn_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, file: str) -> None:
    run = copied(dqn_run, tmp_path) / "dqn" / "CartPole-v1_1"
    marker = tmp_path / "marker"
    payload_pickle(run / file, marker)
    line = refused(capsys, lambda: resume(run))
    assert f"sb3-course train: error: Refusing {str(run / file)!r}: it un-pickles io.open" in line
    assert "--trust-pickle" in line and not marker.exists()
    with contextlib.suppress(BaseException):
        resume(run, "--trust-pickle")
    assert marker.exists()


def test_train_i_loads_a_payload_zip_safely(dqn_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Every pickle of the -i zip is the payload: the zip is rebuilt from its plain fields, the payload never runs."""
    run = copied(dqn_run, tmp_path) / "dqn" / "CartPole-v1_1"
    marker = tmp_path / "marker"
    poisoned = poison(run / "CartPole-v1.zip", tmp_path / "poisoned.zip", marker)
    shutil.copy(poisoned, run / "CartPole-v1.zip")
    resume(run)
    assert "Resuming at num_timesteps=64" in capsys.readouterr().out and not marker.exists()
    shutil.copy(poisoned, run / "CartPole-v1.zip")  # (the resumed run saved its own)
    with contextlib.suppress(BaseException):
        resume(run, "--trust-pickle")
    assert marker.exists()


# ---- FQI's collection_policy and collect --model ----------------------------------------------------------------------


def test_fqi_loads_its_collection_policy_safely(tmp_path: Path) -> None:
    """A saved collection model is loaded with safe_load (every pickle a payload: none runs); allow_pickle=True un-pickles."""
    collector = saved(DQN("MlpPolicy", identity_env("discrete", 20), policy_kwargs=dict(net_arch=[8])), tmp_path / "dqn.zip")
    marker = tmp_path / "marker"
    poisoned = str(poison(collector, tmp_path / "poisoned.zip", marker))
    model = identity_fqi("discrete", collection_policy=poisoned, exploration_final_eps=0.0)
    model.learn(40)
    assert isinstance(model._collection_model, DQN) and not marker.exists()
    assert_same_parameters(model._collection_model, DQN.load(collector))
    # a zip only un-pickling could rebuild: refused, naming the entry and the opt-in
    custom = saved(PPO(MyPolicy, identity_env("discrete", 20), n_steps=32, batch_size=32), tmp_path / "custom.zip")
    with pytest.raises(UnsafeFileError, match=r"entry 'policy_class'.*allow_pickle=True loads it with PPO\.load"):
        identity_fqi("discrete", collection_policy=f"ppo:{poison(custom, tmp_path / 'p2.zip', marker)}").learn(40)
    assert not marker.exists()
    with contextlib.suppress(Exception):
        identity_fqi("discrete", collection_policy=poisoned, allow_pickle=True).learn(40)
    assert marker.exists()


@pytest.mark.parametrize("kind", ["dqn", "her"])
def test_replay_buffer_pkl_rebuilt_without_unpickling_code(tmp_path: Path, kind: str) -> None:
    """SB3's buffers (HER's: Dict spaces, object arrays of infos, its goal strategy) read back as pickle.load reads them."""
    if kind == "her":
        env = BitFlippingEnv(n_bits=4, continuous=False, max_steps=4)
        model: Any = DQN("MultiInputPolicy", env, buffer_size=100, learning_starts=10, replay_buffer_class=HerReplayBuffer)
    else:
        model = DQN("MlpPolicy", "CartPole-v1", buffer_size=100, learning_starts=10, policy_kwargs=dict(net_arch=[8]))
    model.learn(40)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    buffer = load_replay_buffer_pkl(tmp_path / "buffer.pkl")
    with open(tmp_path / "buffer.pkl", "rb") as file:  # our own file
        reference = pickle.load(file)
    assert (
        type(buffer) is type(reference) and buffer.pos == reference.pos and buffer.observation_space == model.observation_space
    )
    for name in ("observations", "actions", "rewards", "dones"):
        saved, expected = getattr(buffer, name), getattr(reference, name)
        for key in saved if isinstance(saved, dict) else [None]:
            np.testing.assert_array_equal(saved[key] if key else saved, expected[key] if key else expected)
    with pytest.raises(UnsafeFileError, match=r"buffer\.pkl'.*un-pickles io\.open"):
        load_replay_buffer_pkl(payload_pickle(tmp_path / "buffer.pkl", tmp_path / "marker"))
    assert not (tmp_path / "marker").exists()


@pytest.mark.parametrize("text", ["a: !!timestamp 0", "a: !!int x", "a: !!bool maybe", "a: !!float []", "- 1"])
def test_malformed_config_yml_is_one_error_naming_the_file(tmp_path: Path, text: str) -> None:
    # PyYAML builds a malformed tagged scalar with a built-in error (AttributeError for !!timestamp; found by make fuzz)
    (tmp_path / "config.yml").write_text(text + "\n")
    with pytest.raises(ValueError, match=re.escape(f"Invalid {str(tmp_path / 'config.yml')!r}")):
        read_zoo_yaml(tmp_path / "config.yml")
