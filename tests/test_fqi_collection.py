"""
How FQI collects its dataset online: its own epsilon-greedy policy, uniformly random actions, another model (an
object, a saved DQN, a PPO ``ALGO:PATH``), action noise for Box actions, the exploration schedule; and what of the
collection model a saved FQI keeps.
"""

import json
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import TINY
from helpers.asserts import greedy
from helpers.callbacks import learn_logged
from helpers.identity import FQI_EP_LENGTH, identity_env, identity_fqi, record_buffer_sizes
from stable_baselines3 import DQN, PPO, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_course import FQI
from sb3_course.fqi.collection import noisy_epsilon_greedy

ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=50),
}
LOG_KEYS = ("train/loss", "train/q_mean", "train/target_mean", "train/n_iterations", "rollout/exploration_rate")


def fqi_kwargs(**kwargs: Any) -> dict[str, Any]:
    return {**TINY[FQI], **kwargs}


def assert_logs(logged: dict[str, list[Any]]) -> None:
    for key in LOG_KEYS:
        assert key in logged, key
        assert all(np.isfinite(value) for value in logged[key]), key


# ---- the collection policy ------------------------------------------------------------------------------------------


def collection_model(kind: str, tmp_path, as_path: bool):
    model: DQN | TD3
    if kind == "discrete":
        model = DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=1)
    else:
        model = TD3("MlpPolicy", ENVS["box"](), buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=1)
    if not as_path:
        return model, model
    model.save(tmp_path / "collector.zip")
    return str(tmp_path / "collector.zip"), model


class RecordActions(BaseCallback):
    """The action taken, and the observation it was taken in, at every env step."""

    model: FQI

    def __init__(self) -> None:
        super().__init__()
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.greedy: list[np.ndarray] = []

    def _on_step(self) -> bool:
        # (the model's _last_obs is still the observation the action was taken in)
        assert isinstance(self.model._last_obs, np.ndarray)
        self.obs.append(np.copy(self.model._last_obs))
        self.actions.append(np.copy(self.locals["actions"]))
        if isinstance(self.model.action_space, spaces.Discrete):
            self.greedy.append(self.model.predict(self.model._last_obs, deterministic=True)[0])
        return True


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("as_path", [False, True])
def test_collection_policy_saved_model(tmp_path, kind, as_path):
    """With exploration 0, the actions collected are the given model's greedy ones (not FQI's)."""
    collection_policy, collector = collection_model(kind, tmp_path, as_path)
    n_envs = 2 if as_path else 1
    model = FQI(
        "MlpPolicy",
        make_vec_env(ENVS[kind], n_envs=n_envs, seed=0),
        **fqi_kwargs(
            collection_policy=collection_policy, exploration_initial_eps=0.0, exploration_final_eps=0.0, train_freq=50
        ),
    )
    callback = RecordActions()
    assert_logs(learn_logged(model, 200, callback))
    if as_path:
        assert isinstance(model._collection_model, type(collector))
        collector = model._collection_model
    assert model._n_iterations == 4 * 2
    for obs, actions in zip(callback.obs, callback.actions, strict=True):
        np.testing.assert_allclose(actions, collector.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-6)


def test_collection_policy_ppo_zip(tmp_path):
    """A PPO (or A2C) .zip works as 'ppo:PATH'; the bare path is ambiguous (A2C and PPO share a policy): clear error."""
    ppo = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, policy_kwargs=dict(net_arch=[16]), device="cpu")
    ppo.save(tmp_path / "ppo.zip")
    model = FQI(
        "MlpPolicy", "CartPole-v1", **fqi_kwargs(collection_policy=f"ppo:{tmp_path / 'ppo.zip'}", exploration_final_eps=0.0)
    )
    model.learn(100)
    assert model._n_iterations == 2
    assert isinstance(model._collection_model, PPO)
    ambiguous = FQI("MlpPolicy", "CartPole-v1", **fqi_kwargs(collection_policy=str(tmp_path / "ppo.zip")))
    with pytest.raises(ValueError, match="ALGO:"):
        ambiguous.learn(100)
    with pytest.raises(ValueError, match="Unknown algorithm"):
        FQI("MlpPolicy", "CartPole-v1", **fqi_kwargs(collection_policy=f"nosuch:{tmp_path / 'ppo.zip'}")).learn(100)


@pytest.mark.parametrize("kind", list(ENVS))
def test_collection_policy_epsilon_greedy_and_random(kind):
    """epsilon 0: epsilon_greedy collects FQI's own greedy actions; "random" does not, whatever epsilon."""
    for collection_policy in ("epsilon_greedy", "random"):
        model = FQI(
            "MlpPolicy",
            make_vec_env(ENVS[kind], n_envs=2, seed=0),
            **fqi_kwargs(collection_policy=collection_policy, exploration_initial_eps=0.0, exploration_final_eps=0.0),
        )
        callback = RecordActions()
        model.learn(200, callback=callback)
        assert model._n_iterations == 4
        actions = np.concatenate(callback.actions)
        assert all(model.action_space.contains(action) for action in actions)
        if kind == "discrete":
            greedy = np.concatenate(callback.greedy)
            if collection_policy == "epsilon_greedy":
                np.testing.assert_array_equal(actions, greedy)
            else:
                assert (actions != greedy).mean() > 0.2
        elif collection_policy == "random":
            # uniform over [-2, 2]: spread over the whole box
            assert actions.min() < -1.5 and actions.max() > 1.5


# ---- action noise and the exploration schedule ---------------------------------------------------------------------


class ConstantNoise(ActionNoise):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def __call__(self) -> np.ndarray:
        return np.array([self.value])


def test_action_noise_box():
    """Box actions: the greedy (CEM) action plus the noise, in the scaled space, clipped, as SB3's TD3 does."""
    model = FQI("MlpPolicy", ENVS["box"](), **fqi_kwargs(exploration_initial_eps=0.0, exploration_final_eps=0.0))
    model.exploration_rate = 0.0
    observations = np.stack([model.observation_space.sample() for _ in range(3)])
    model.n_envs = 3
    greedy, _ = model.predict(observations, deterministic=True)
    for value in (0.3, -5.0):
        noisy = noisy_epsilon_greedy(model, observations, model.exploration_rate, model.policy, ConstantNoise(value))
        expected = model.policy.unscale_action(np.clip(model.policy.scale_action(greedy) + value, -1.0, 1.0))
        np.testing.assert_allclose(noisy, expected, atol=0.05)  # up to the CEM's own randomness
    assert np.allclose(noisy, model.action_space.low)  # -5 in the scaled space: clipped to the lowest torque


def test_action_noise_collects_through_the_zoo_noise():
    """The zoo's noise objects work: OU noise with epsilon 0 collects correlated, non-greedy actions within bounds."""
    env = ENVS["box"]()
    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(1), sigma=0.5 * np.ones(1))
    model = FQI("MlpPolicy", env, action_noise=noise, **fqi_kwargs(exploration_initial_eps=0.0, exploration_final_eps=0.0))
    model.learn(200)
    actions = model.replay_buffer.actions[: model.replay_buffer.size(), 0, 0]
    assert np.all(np.abs(actions) <= 1.0)
    assert np.std(actions) > 0.05


def test_action_noise_needs_box():
    with pytest.raises(ValueError, match=r"Invalid action_noise=.*Box"):
        FQI("MlpPolicy", ENVS["discrete"](), action_noise=NormalActionNoise(np.zeros(1), np.ones(1)), **fqi_kwargs())


def test_exploration_schedule() -> None:
    model = FQI("MlpPolicy", "CartPole-v1", **fqi_kwargs(exploration_fraction=0.5, exploration_final_eps=0.1, train_freq=50))
    rates = []

    class Rates(BaseCallback):
        model: FQI

        def _on_step(self) -> bool:
            rates.append(self.model.exploration_rate)
            return True

    model.learn(200, callback=Rates())
    # (recorded before the step's update: the first is the initial 0.0 attribute, then the schedule)
    assert rates[1] == pytest.approx(1.0 - 0.9 * (1 / 200) / 0.5)
    assert rates[-1] == pytest.approx(0.1)
    assert np.all(np.diff(rates[1:]) <= 1e-12)
    assert model.exploration_rate == pytest.approx(0.1)


# ---- a saved FQI and its collection model ---------------------------------------------------------------------------


def saved_dqn(tmp_path) -> str:
    dqn = DQN("MlpPolicy", IdentityEnv(4), buffer_size=50_000, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    dqn.save(tmp_path / "dqn.zip")
    return str(tmp_path / "dqn.zip")


def test_collection_model_object_not_saved(tmp_path):
    dqn = DQN("MlpPolicy", IdentityEnv(4), buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu")
    model = identity_fqi("discrete", collection_policy=dqn)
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
    model = identity_fqi("discrete", collection_policy=path)
    model.learn(40)
    model.save(tmp_path / "model.zip")
    loaded = FQI.load(
        tmp_path / "model.zip", env=identity_env("discrete", FQI_EP_LENGTH), device="cpu", collection_policy=path
    )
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
    model = identity_fqi("discrete", collection_policy=path)
    model.learn(40)
    model.save(tmp_path / "model.zip")
    (tmp_path / "dqn.zip").rename(tmp_path / "moved.zip")
    loaded = FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    np.testing.assert_array_equal(greedy(loaded, np.arange(4)), greedy(model, np.arange(4)))


def test_load_with_small_buffer_and_collection_model(tmp_path, monkeypatch):
    """
    FQI.load(path, buffer_size=1) must not allocate a big buffer for the collection model either: the collector is
    only used to act, but load_collection_model loads the DQN with its saved buffer_size (here 50,000).
    """
    path = saved_dqn(tmp_path)
    model = identity_fqi("discrete", collection_policy=path)
    model.save(tmp_path / "model.zip")
    sizes = record_buffer_sizes(monkeypatch)
    FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    assert max(sizes) == 1, f"buffers allocated at load: {sizes}"
