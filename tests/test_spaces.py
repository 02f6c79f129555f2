"""Observation and action spaces REINFORCE supports (and rejects), adapted from SB3's tests/test_spaces.py."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecTransposeImage

from sb3_course import REINFORCE
from sb3_course.common.spaces import check_spaces
from sb3_course.reinforce.reinforce import SUPPORTED_ACTION_SPACES, SUPPORTED_OBSERVATION_SPACES

BOX_OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class SpaceEnv(gym.Env):
    """Random observations and a reward for matching the first observation coordinate; asserts actions are valid."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, ep_length: int = 10):
        self.observation_space = observation_space
        self.action_space = action_space
        self.ep_length = ep_length
        self.t = 0
        self.n_steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.action_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(action), f"{action!r} is not in {self.action_space}"
        self.t += 1
        self.n_steps += 1
        reward = float(np.mean(np.asarray(action, dtype=np.float64)))
        return self.observation_space.sample(), reward, self.t >= self.ep_length, False, {}


def learn(env: gym.Env, policy: str = "MlpPolicy", total_timesteps: int = 200, **kwargs) -> REINFORCE:
    params = dict(n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    params.update(kwargs)
    model = REINFORCE(policy, env, **params)
    model.learn(total_timesteps)
    assert model.num_timesteps >= total_timesteps
    assert model._n_updates >= total_timesteps // (2 * 10)
    for name in ["train/policy_loss", "train/entropy", "train/grad_norm"]:
        assert np.isfinite(model.logger.name_to_value[name]), name
    for param in model.policy.parameters():
        assert th.isfinite(param).all()
    return model


ACTION_SPACES = [
    spaces.Discrete(3),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
    spaces.Box(0.0, 5.0, shape=(3,), dtype=np.float32),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(3),
]


@pytest.mark.parametrize("action_space", ACTION_SPACES, ids=str)
@pytest.mark.parametrize("baseline", ["none", "value"])
def test_action_spaces(action_space, baseline):
    env = SpaceEnv(BOX_OBS, action_space)
    model = learn(env, baseline=baseline)
    assert env.n_steps == model.num_timesteps
    # the stored actions are the policy's samples, shaped as the action space
    obs = np.stack([BOX_OBS.sample() for _ in range(4)])
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.shape == (4, *action_space.shape)
    assert all(action_space.contains(action) for action in actions)


def test_float64_action_space():
    """SB3's test_float64_action_space: the predicted action keeps the float64 dtype."""
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
    env = gym.wrappers.TimeLimit(SpaceEnv(BOX_OBS, action_space, ep_length=1000), max_episode_steps=10)
    model = learn(env, total_timesteps=64)
    initial_obs, _ = env.reset()
    action, _ = model.predict(initial_obs, deterministic=False)
    assert action.dtype == env.action_space.dtype


def test_multidim_box_action_space():
    """SB3 algorithms (PPO, A2C) accept Box actions of any shape; REINFORCE does not reject them, so it must train."""
    action_space = spaces.Box(-1.0, 1.0, shape=(2, 2), dtype=np.float32)
    model = learn(SpaceEnv(BOX_OBS, action_space), total_timesteps=40)
    action, _ = model.predict(BOX_OBS.sample())
    assert action.shape == (2, 2)


OBSERVATION_SPACES = [
    spaces.Discrete(5),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(4),
    spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
    spaces.Box(-1.0, 1.0, shape=(2, 3), dtype=np.float64),
]


@pytest.mark.parametrize("obs_space", OBSERVATION_SPACES, ids=str)
@pytest.mark.parametrize("baseline", ["mean", "value"])
def test_observation_spaces(obs_space, baseline):
    learn(SpaceEnv(obs_space, spaces.Discrete(2)), total_timesteps=100, baseline=baseline)


@pytest.mark.parametrize("baseline", ["none", "value"])
def test_dict_observation_space(baseline):
    obs_space = spaces.Dict(
        {
            "vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
            "disc": spaces.Discrete(3),
            "multi": spaces.MultiBinary(2),
            "md": spaces.MultiDiscrete([2, 2]),
        }
    )
    model = learn(
        SpaceEnv(obs_space, spaces.Box(-1, 1, shape=(2,), dtype=np.float32)), "MultiInputPolicy", 100, baseline=baseline
    )
    action, _ = model.predict(obs_space.sample())
    assert action.shape == (2,)


UNSUPPORTED_ACTION_SPACES = [
    spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)]),
    spaces.Dict({"a": spaces.Discrete(2)}),
    spaces.Text(5),
]


def assert_lists_supported(message: str, names: tuple[str, ...]) -> None:
    for name in names:
        assert name in message, f"{name!r} missing from {message!r}"


@pytest.mark.parametrize("action_space", UNSUPPORTED_ACTION_SPACES, ids=str)
def test_unsupported_action_space(action_space):
    with pytest.raises(ValueError, match="action space") as excinfo:
        REINFORCE("MlpPolicy", SpaceEnv(BOX_OBS, action_space), device="cpu")
    message = str(excinfo.value)
    assert str(action_space) in message
    assert_lists_supported(message, ("Discrete", "Box", "MultiDiscrete", "MultiBinary"))


def test_multidimensional_multibinary_action_space():
    action_space = spaces.MultiBinary([2, 3])
    with pytest.raises(ValueError, match="multi-dimensional") as excinfo:
        REINFORCE("MlpPolicy", SpaceEnv(BOX_OBS, action_space), device="cpu")
    assert "MultiBinary" in str(excinfo.value)


def test_unsupported_tuple_observation_space():
    obs_space = spaces.Tuple([BOX_OBS, spaces.Discrete(2)])
    with pytest.raises(ValueError, match="observation space") as excinfo:
        REINFORCE("MlpPolicy", SpaceEnv(obs_space, spaces.Discrete(2)), device="cpu")
    message = str(excinfo.value)
    assert "Tuple" in message
    assert_lists_supported(message, ("Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"))


def test_unsupported_nested_dict_observation_space():
    obs_space = spaces.Dict({"outer": spaces.Dict({"inner": BOX_OBS})})
    # SB3's DummyVecEnv refuses nested spaces before the algorithm sees them
    with pytest.raises((ValueError, NotImplementedError), match=r"(?i)nested"):
        REINFORCE("MultiInputPolicy", SpaceEnv(obs_space, spaces.Discrete(2)), device="cpu")
    # the algorithm's own check, for VecEnvs that do not refuse them
    model = SimpleNamespace(observation_space=obs_space, action_space=spaces.Discrete(2))
    with pytest.raises(ValueError, match="observation space") as excinfo:
        check_spaces(model, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)  # type: ignore[arg-type]
    message = str(excinfo.value)
    assert "inner" in message and "nested" in message
    assert_lists_supported(message, ("Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"))

    tuple_inside = SimpleNamespace(
        observation_space=spaces.Dict({"t": spaces.Tuple([BOX_OBS])}), action_space=spaces.Discrete(2)
    )
    with pytest.raises(ValueError, match="observation space"):
        check_spaces(tuple_inside, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)  # type: ignore[arg-type]


def test_supported_spaces_pass_check():
    for action_space in ACTION_SPACES:
        for obs_space in [*OBSERVATION_SPACES, spaces.Dict({"a": BOX_OBS, "b": spaces.Discrete(2)})]:
            check_spaces(
                SimpleNamespace(observation_space=obs_space, action_space=action_space),
                SUPPORTED_OBSERVATION_SPACES,
                SUPPORTED_ACTION_SPACES,
            )  # type: ignore[arg-type]


def test_image_observation():
    """Image observations (uint8, channel-last) go through the CnnPolicy's DQN2013CNN (transposed by SB3)."""
    obs_space = spaces.Box(0, 255, shape=(36, 36, 1), dtype=np.uint8)
    env = make_vec_env(lambda: SpaceEnv(obs_space, spaces.Discrete(2), ep_length=3), n_envs=2)
    model = REINFORCE(
        "CnnPolicy",
        env,
        n_episodes=2,
        baseline="none",
        policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=16)),
        device="cpu",
        seed=0,
    )
    assert isinstance(model.get_env(), VecTransposeImage)
    model.learn(6)
    assert model._n_updates == 1
    assert model.rollout_buffer.n_pending_steps == 0


@pytest.mark.parametrize(
    "obs_space",
    [
        spaces.Discrete(4),
        spaces.MultiBinary(3),
        spaces.MultiDiscrete([2, 3]),
        spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(3)}),
    ],
    ids=str,
)
def test_truncated_episodes_bootstrap(obs_space):
    """Time-limit cuts: V(s_T) of the final observation (of every observation type) bootstraps the returns."""
    env = gym.wrappers.TimeLimit(SpaceEnv(obs_space, spaces.Discrete(2), ep_length=1000), max_episode_steps=5)
    policy = "MultiInputPolicy" if isinstance(obs_space, spaces.Dict) else "MlpPolicy"
    model = learn(env, policy, total_timesteps=30, baseline="value")
    assert np.isfinite(model.logger.name_to_value["train/value_loss"])
