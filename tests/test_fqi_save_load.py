"""Saving and loading FQI (SB3's tests/test_save_load.py, adapted), online and offline, discrete and continuous."""

import io
import json
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common import buffers
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_course import FQI
from sb3_course.fqi.policies import CEMQPolicy, FQIPolicy

EP_LENGTH = 20


def make_env(kind: str) -> gym.Env:
    return IdentityEnv(4, ep_length=EP_LENGTH) if kind == "discrete" else IdentityEnvBox(ep_length=EP_LENGTH)


def observation_batch(kind: str) -> np.ndarray:
    return np.arange(4) if kind == "discrete" else np.linspace(-1, 1, 7, dtype=np.float32).reshape(-1, 1)


HYPERPARAMETERS = dict(
    n_iterations=2,
    gradient_steps=7,
    double_q=True,
    reset_each_iteration=True,
    loss="mse",
    gamma=0.8,
    max_grad_norm=3.0,
    target_batch_size=4096,
    exploration_fraction=0.3,
    exploration_initial_eps=0.9,
    exploration_final_eps=0.02,
    collection_policy="epsilon_greedy",
)


def make_model(kind: str, env: gym.Env | None = None, **kwargs: Any) -> FQI:
    params: dict[str, Any] = dict(
        HYPERPARAMETERS,
        train_freq=40,
        batch_size=32,
        buffer_size=500,
        learning_rate=3e-3,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    if kind == "box":
        params["policy_kwargs"] = dict(net_arch=[16], cem_population=16, cem_iterations=2, cem_elite_frac=0.25)
    params.update(kwargs)
    return FQI("MlpPolicy", make_env(kind) if env is None else env, **params)


def cpu_state_dict(module: th.nn.Module) -> dict[str, th.Tensor]:
    return {name: tensor.detach().cpu().clone() for name, tensor in module.state_dict().items()}


def assert_same_state(expected: Any, actual: Any, where: str = "") -> None:
    """Recursive equality of (optimizer) state dicts: tensors with allclose, the rest with ==."""
    if isinstance(expected, th.Tensor):
        assert isinstance(actual, th.Tensor), where
        assert th.allclose(expected.cpu().float(), actual.cpu().float()), where
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and set(expected) == set(actual), where
        for key in expected:
            assert_same_state(expected[key], actual[key], f"{where}/{key}")
    elif isinstance(expected, list | tuple):
        assert len(expected) == len(actual), where
        for i, (item, other) in enumerate(zip(expected, actual, strict=True)):
            assert_same_state(item, other, f"{where}[{i}]")
    else:
        assert expected == actual, where


def greedy(model: FQI | FQIPolicy | CEMQPolicy, obs: np.ndarray) -> np.ndarray:
    # CEM samples from torch's global generator: the same seed for every model compared
    th.manual_seed(123)
    return model.predict(obs, deterministic=True)[0]


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_save_load(tmp_path, kind):
    model = make_model(kind)
    model.learn(120)
    assert model._n_iterations == 3 * 2
    obs = observation_batch(kind)
    params = cpu_state_dict(model.policy)
    actions = greedy(model, obs)
    optimizer_state = model.policy.optimizer.state_dict()
    assert len(optimizer_state["state"]) > 0, "Adam has no state: nothing would be checked"
    num_timesteps, n_iterations, n_updates = model.num_timesteps, model._n_iterations, model._n_updates
    exploration_rate = model.exploration_rate
    model.save(tmp_path / "model.zip")
    del model

    for device in ["cpu", "auto"]:
        loaded = FQI.load(tmp_path / "model.zip", env=make_env(kind), device=device)
        assert isinstance(loaded.policy, FQIPolicy if kind == "discrete" else CEMQPolicy)
        loaded_params = cpu_state_dict(loaded.policy)
        assert set(loaded_params) == set(params)
        for name, tensor in params.items():
            assert th.allclose(tensor, loaded_params[name]), name
        # (allclose, not equal: "auto" may be a GPU, whose float results differ in the last bits)
        np.testing.assert_allclose(greedy(loaded, obs), actions, rtol=1e-5, atol=1e-5)
        assert loaded.num_timesteps == num_timesteps
        assert (loaded._n_iterations, loaded._n_updates) == (n_iterations, n_updates)
        assert loaded.exploration_rate == exploration_rate
        for name, value in HYPERPARAMETERS.items():
            assert getattr(loaded, name) == value, name
        assert loaded.train_freq.frequency == 40
        assert loaded.replay_buffer.buffer_size == 500
        assert_same_state(optimizer_state, loaded.policy.optimizer.state_dict(), "optimizer")
        if kind == "box":
            assert loaded.policy.cem_kwargs == dict(iterations=2, population=16, elite_frac=0.25, initial_std=1.0)

    # continue training: the timesteps go on, the parameters move
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == num_timesteps + 40
    assert loaded._n_iterations == n_iterations + 2
    moved = cpu_state_dict(loaded.policy)
    assert any(not th.allclose(params[name], moved[name]) for name in params)


def test_set_env(tmp_path):
    model = make_model("discrete")
    model.learn(40)
    model.save(tmp_path / "model.zip")
    loaded = FQI.load(tmp_path / "model.zip", device="cpu")
    assert loaded.get_env() is None
    loaded.set_env(DummyVecEnv([lambda: make_env("discrete")]))
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == 80
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        loaded.set_env(DummyVecEnv([lambda: make_env("box")]))


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_save_load_policy(tmp_path, kind):
    model = make_model(kind)
    model.learn(40)
    obs = observation_batch(kind)
    policy = model.policy
    actions = greedy(policy, obs)
    policy.save(tmp_path / "policy.pkl")
    policy_class = FQIPolicy if kind == "discrete" else CEMQPolicy
    for device in ["cpu", "auto"]:
        loaded = policy_class.load(tmp_path / "policy.pkl", device=device)
        assert type(loaded) is type(policy)
        np.testing.assert_allclose(greedy(loaded, obs), actions, rtol=1e-5, atol=1e-5)
        loaded_params = cpu_state_dict(loaded)
        for name, tensor in cpu_state_dict(policy).items():
            assert th.allclose(tensor, loaded_params[name]), name
        if kind == "box":
            assert loaded.cem_kwargs == policy.cem_kwargs
            assert loaded.net_arch == [16]


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_replay_buffer_round_trip(tmp_path, kind):
    model = make_model(kind, buffer_size=100)
    model.learn(80)
    buffer = model.replay_buffer
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = make_model(kind, buffer_size=100, seed=1)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    other = loaded.replay_buffer
    assert other is not buffer
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(other, name), getattr(buffer, name), err_msg=name)
    assert (other.pos, other.full, other.size()) == (buffer.pos, buffer.full, 80)
    assert other.device == loaded.device
    if kind == "box":
        # Box actions stay scaled to [-1, 1] in the buffer
        assert np.abs(other.actions).max() <= 1.0
    loaded.learn(40)
    assert loaded.replay_buffer is other and other.full


def test_load_with_small_buffer(tmp_path, monkeypatch):
    """FQI.load(path, buffer_size=1) (what enjoy does) allocates no buffer of the saved size."""
    model = make_model("discrete", buffer_size=100_000)
    model.save(tmp_path / "model.zip")
    sizes = record_buffer_sizes(monkeypatch)
    loaded = FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    assert loaded.replay_buffer.buffer_size == 1
    assert sizes == [1]
    assert FQI.load(tmp_path / "model.zip", device="cpu").replay_buffer.buffer_size == 100_000


def record_buffer_sizes(monkeypatch) -> list[int]:
    sizes: list[int] = []
    original = buffers.ReplayBuffer.__init__

    def init(self, buffer_size, *args, **kwargs):
        sizes.append(int(buffer_size))
        original(self, buffer_size, *args, **kwargs)

    monkeypatch.setattr(buffers.ReplayBuffer, "__init__", init)
    return sizes


class Rates(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.rates: list[float] = []

    def _on_rollout_end(self) -> None:
        self.rates.append(self.model.exploration_rate)

    def _on_step(self) -> bool:
        return True


def test_exploration_continues_after_reload(tmp_path):
    """SB3 #1629: with reset_num_timesteps=False the schedule goes on from the saved progress, it does not restart."""
    kwargs = dict(exploration_fraction=0.5, exploration_initial_eps=1.0, exploration_final_eps=0.05)
    model = make_model("discrete", **kwargs)
    model.learn(200)
    assert model.exploration_rate == pytest.approx(0.05)
    model.save(tmp_path / "model.zip")

    continued = Rates()
    model.learn(200, reset_num_timesteps=False, callback=continued)
    loaded = FQI.load(tmp_path / "model.zip", env=make_env("discrete"), device="cpu")
    after_load = Rates()
    loaded.learn(200, reset_num_timesteps=False, callback=after_load)
    assert after_load.rates == pytest.approx(continued.rates)
    # 200 of 400 steps done: past the exploration fraction, epsilon stays at its final value
    assert after_load.rates == pytest.approx([0.05] * 5)
    # the check can fail: a restart explores again
    restarted = Rates()
    FQI.load(tmp_path / "model.zip", env=make_env("discrete"), device="cpu").learn(200, callback=restarted)
    assert restarted.rates[0] > 0.5


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_saved_zip_is_safe_to_load(tmp_path, kind):
    """Every tensor file in the zip loads with weights_only=True; FQI's own data is plain JSON values."""
    model = make_model(kind)
    model.learn(80)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        names = set(archive.namelist())
        assert {"policy.pth", "policy.optimizer.pth"} <= names
        pth_files = {name for name in names if name.endswith(".pth")}
        assert pth_files - {"pytorch_variables.pth"} == {"policy.pth", "policy.optimizer.pth"}
        for name in pth_files:
            th.load(io.BytesIO(archive.read(name)), weights_only=True)
        policy_state = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
        assert set(policy_state) == set(model.policy.state_dict())
        assert any(name.startswith("q_net_target.") for name in policy_state)
        optimizer_state = th.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
        assert len(optimizer_state["state"]) > 0
        data = json.loads(archive.read("data"))
    for name, value in HYPERPARAMETERS.items():
        assert data[name] == value, name
    for name in ("_n_iterations", "exploration_rate"):
        assert not isinstance(data[name], dict), name
    # the replay buffer is not in the zip; neither are the per-round statistics
    for name in ("replay_buffer", "_losses", "_q_means", "_collection_model", "exploration_schedule"):
        assert name not in data, name


class Payload:
    """An arbitrary (pickled) object: what a weights_only load must refuse."""


def test_load_rejects_tampered_state(tmp_path):
    model = make_model("discrete")
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    buffer = io.BytesIO()
    th.save({"state": {}, "param_groups": [], "evil": Payload()}, buffer)
    entries["policy.optimizer.pth"] = buffer.getvalue()
    with zipfile.ZipFile(tmp_path / "tampered.zip", "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    with pytest.raises(Exception, match=r"(?i)weights_only|unsupported global"):
        FQI.load(tmp_path / "tampered.zip", device="cpu")


# ---- offline models -------------------------------------------------------------------------------------------------


class CountSteps(gym.Wrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.n_steps = 0

    def step(self, action):
        self.n_steps += 1
        return super().step(action)


def collected_buffer(kind: str, n: int = 200) -> buffers.ReplayBuffer:
    model = make_model(kind, buffer_size=n, collection_policy="random", seed=5)
    model.learn(n)
    assert model.replay_buffer.full
    return model.replay_buffer


def test_offline_pkl_dataset_survives(tmp_path):
    """A .pkl dataset path is saved with the model; the loaded model gets its dataset back at the next learn()."""
    online = make_model("discrete", buffer_size=200, collection_policy="random")
    online.learn(200)
    online.save_replay_buffer(tmp_path / "dataset.pkl")
    dataset = str(tmp_path / "dataset.pkl")
    model = make_model("discrete", env=CountSteps(make_env("discrete")), dataset=dataset)
    assert model.replay_buffer.size() == 200
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    with zipfile.ZipFile(tmp_path / "offline.zip") as archive:
        assert json.loads(archive.read("data"))["dataset"] == dataset

    env = CountSteps(make_env("discrete"))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
    assert loaded.dataset == dataset
    assert loaded.replay_buffer.buffer_size == 1  # not loaded until it trains
    loaded.learn(14, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer.size() == 200
    np.testing.assert_array_equal(loaded.replay_buffer.observations, online.replay_buffer.observations)
    assert loaded.num_timesteps == 28
    assert loaded._n_iterations == 4


def test_offline_minari_dataset_survives(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    from sb3_course.offline.collect import collect_dataset

    collect_dataset("CartPole-v1", "test/saveload-v0", 150, seed=0)
    kwargs: dict[str, Any] = dict(dataset="test/saveload-v0", n_iterations=1, gradient_steps=10, batch_size=16)
    model = FQI("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0, **kwargs)
    assert model.replay_buffer.size() == 150
    model.learn(20)
    model.save(tmp_path / "offline.zip")
    env = CountSteps(gym.make("CartPole-v1"))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
    assert loaded.dataset == "test/saveload-v0"
    assert (loaded.n_iterations, loaded.gradient_steps, loaded.batch_size) == (1, 10, 16)
    loaded.learn(20, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer.size() == 150
    assert loaded.num_timesteps == 40


def test_offline_buffer_object_given_again_at_load(tmp_path):
    """A ReplayBuffer object is not saved with the model; FQI.load(..., dataset=buffer) gives it back."""
    dataset = collected_buffer("discrete")
    model = make_model("discrete", dataset=dataset)
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    with zipfile.ZipFile(tmp_path / "offline.zip") as archive:
        assert "dataset" not in json.loads(archive.read("data"))
    env = CountSteps(make_env("discrete"))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu", dataset=dataset)
    loaded.learn(14, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer is dataset


def test_offline_buffer_object_not_given_back(tmp_path):
    """
    A model trained offline on a ReplayBuffer object, saved, loaded without it: learn() must not silently switch to
    online training on a 1-transition buffer (the offline constructor saved buffer_size=1) and step the env;
    it should raise a ValueError that says to pass the dataset again.
    """
    model = make_model("discrete", dataset=collected_buffer("discrete"))
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    env = CountSteps(make_env("discrete"))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
    try:
        loaded.learn(14, reset_num_timesteps=False)
    except ValueError as error:
        assert "dataset" in str(error)
    assert env.n_steps == 0, f"the offline model stepped the env {env.n_steps} times, with a buffer of 1 transition"


# ---- collection models ----------------------------------------------------------------------------------------------


def saved_dqn(tmp_path) -> str:
    dqn = DQN("MlpPolicy", IdentityEnv(4), buffer_size=50_000, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    dqn.save(tmp_path / "dqn.zip")
    return str(tmp_path / "dqn.zip")


def test_collection_model_object_not_saved(tmp_path):
    dqn = DQN("MlpPolicy", IdentityEnv(4), buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu")
    model = make_model("discrete", collection_policy=dqn)
    model.learn(40)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert "collection_policy" not in data and "_collection_model" not in data
    loaded = FQI.load(tmp_path / "model.zip", device="cpu")
    assert loaded.collection_policy == "epsilon_greedy"
    assert loaded._collection_model is None


def test_collection_model_path_saved(tmp_path):
    path = saved_dqn(tmp_path)
    model = make_model("discrete", collection_policy=path)
    model.learn(40)
    model.save(tmp_path / "model.zip")
    loaded = FQI.load(tmp_path / "model.zip", env=make_env("discrete"), device="cpu")
    assert loaded.collection_policy == path
    loaded.learn(40, reset_num_timesteps=False)
    # loaded when collection starts, with a replay buffer of 1 (it only acts)
    assert isinstance(loaded._collection_model, DQN)
    assert loaded._collection_model.replay_buffer.buffer_size == 1
    assert loaded.num_timesteps == 80


def test_load_for_inference_without_the_collection_model(tmp_path):
    """
    enjoy / predict on a model that collected with a saved DQN must not need that DQN's file any more (moved, or
    a relative path from another working directory): FQI.load fails today because _setup_model loads it eagerly.
    """
    path = saved_dqn(tmp_path)
    model = make_model("discrete", collection_policy=path)
    model.learn(40)
    model.save(tmp_path / "model.zip")
    (tmp_path / "dqn.zip").rename(tmp_path / "moved.zip")
    loaded = FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    np.testing.assert_array_equal(greedy(loaded, observation_batch("discrete")), greedy(model, observation_batch("discrete")))


def test_load_with_small_buffer_and_collection_model(tmp_path, monkeypatch):
    """
    FQI.load(path, buffer_size=1) must not allocate a big buffer for the collection model either: the collector is
    only used to act, but load_collection_model loads the DQN with its saved buffer_size (here 50,000).
    """
    path = saved_dqn(tmp_path)
    model = make_model("discrete", collection_policy=path)
    model.save(tmp_path / "model.zip")
    sizes = record_buffer_sizes(monkeypatch)
    FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    assert max(sizes) == 1, f"buffers allocated at load: {sizes}"


def test_offline_observation_space_change_refused(tmp_path):
    """A saved model's dataset still has to match the env it is loaded with."""
    dataset = collected_buffer("discrete")
    model = make_model("discrete", dataset=dataset)
    model.save(tmp_path / "offline.zip")
    env = gym.make("CartPole-v1")
    assert env.observation_space != spaces.Discrete(4)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
