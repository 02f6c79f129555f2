"""REINFORCE.predict, adapted from SB3's tests/test_predict.py (and test_spaces.py's float64 action test)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_course import REINFORCE

ACTION_SPACES = {
    "discrete": spaces.Discrete(3),
    "box32": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float32),
    "box64": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float64),
    "multidiscrete": spaces.MultiDiscrete([2, 3, 4]),
    "multibinary": spaces.MultiBinary(3),
}


class SpaceEnv(gym.Env):
    """Random observations; every action the env receives must belong to its action space."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, ep_length: int = 5):
        self.observation_space = observation_space
        self.action_space = action_space
        self.ep_length = ep_length
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(action), f"{action!r} is not in {self.action_space}"
        self.t += 1
        return self.observation_space.sample(), 1.0, self.t >= self.ep_length, False, {}


OBS_SPACE = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


def make_model(action_space: spaces.Space, device: str = "cpu", **kwargs) -> REINFORCE:
    return REINFORCE(
        "MlpPolicy",
        SpaceEnv(OBS_SPACE, action_space),
        **{"n_episodes": 2, "policy_kwargs": dict(net_arch=[16]), "device": device, "seed": 0, **kwargs},
    )


def assert_valid_action(action, action_space: spaces.Space) -> None:
    assert isinstance(action, np.ndarray)
    assert action.shape == action_space.shape
    assert action_space.contains(action), f"{action!r} is not in {action_space}"
    if isinstance(action_space, spaces.Box):
        # SB3: the action keeps the dtype of the action space (float64 included)
        assert action.dtype == action_space.dtype
    elif isinstance(action_space, spaces.Discrete | spaces.MultiDiscrete):
        assert np.issubdtype(action.dtype, np.integer)


@pytest.mark.parametrize("name", list(ACTION_SPACES))
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_single_observation(name, deterministic):
    action_space = ACTION_SPACES[name]
    model = make_model(action_space)
    model.learn(20)
    env = SpaceEnv(OBS_SPACE, action_space)
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        action, state = model.predict(obs, deterministic=deterministic)
        assert state is None
        assert_valid_action(action, action_space)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()


@pytest.mark.parametrize("name", list(ACTION_SPACES))
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_vec_env(name, deterministic):
    action_space = ACTION_SPACES[name]
    model = make_model(action_space)
    vec_env = make_vec_env(lambda: SpaceEnv(OBS_SPACE, action_space), n_envs=3, seed=1)
    obs = vec_env.reset()
    for _ in range(6):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert isinstance(actions, np.ndarray)
        assert actions.shape == (3, *action_space.shape)
        for action in actions:
            assert action_space.contains(action), f"{action!r} is not in {action_space}"
        if isinstance(action_space, spaces.Box):
            assert actions.dtype == action_space.dtype
        obs, _, _, _ = vec_env.step(actions)


@pytest.mark.parametrize("name", list(ACTION_SPACES))
def test_deterministic_vs_stochastic(name):
    """The mode of the distribution is the same every time; samples from a near-uniform initial policy are not."""
    action_space = ACTION_SPACES[name]
    model = make_model(action_space)
    obs = np.repeat(OBS_SPACE.sample()[None], 32, axis=0)
    deterministic, _ = model.predict(obs, deterministic=True)
    assert (deterministic == deterministic[0]).all()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], deterministic)
    stochastic, _ = model.predict(obs, deterministic=False)
    assert not (stochastic == stochastic[0]).all()


def test_stochastic_box_action_is_clipped():
    """Gaussian samples are clipped to the bounds of the action space by predict (SB3's behaviour)."""
    action_space = spaces.Box(-0.1, 0.1, shape=(4,), dtype=np.float32)
    model = make_model(action_space, policy_kwargs=dict(net_arch=[16], log_std_init=1.0))
    obs = np.repeat(OBS_SPACE.sample()[None], 64, axis=0)
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.min() == pytest.approx(-0.1) and actions.max() == pytest.approx(0.1)
    assert all(action_space.contains(action) for action in actions)


@pytest.mark.parametrize("device", ["cpu", "auto"])
def test_predict_device(device):
    model = REINFORCE("MlpPolicy", "CartPole-v1", n_episodes=2, policy_kwargs=dict(net_arch=[16]), device=device, seed=0)
    model.learn(50)
    env = model.get_env()
    obs = env.reset()
    action, _ = model.predict(obs)
    assert action.shape == (1,)
    assert env.action_space.contains(action[0])
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == ()
    assert env.action_space.contains(single)


def test_auto_wrap():
    """A gym env is wrapped into a VecEnv."""
    model = REINFORCE("MlpPolicy", gym.make("CartPole-v1"), n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu")
    assert isinstance(model.get_env(), VecEnv)
    assert model.get_env().num_envs == 1
    model.learn(20)


def test_predict_wrong_shape():
    model = make_model(spaces.Discrete(3))
    with pytest.raises(ValueError, match="Unexpected observation shape"):
        model.predict(np.zeros((2, 4), dtype=np.float32))


def test_predict_dict_observation():
    obs_space = spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(4)})
    action_space = spaces.MultiDiscrete([3, 2])
    model = REINFORCE(
        "MultiInputPolicy",
        SpaceEnv(obs_space, action_space),
        n_episodes=2,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    model.learn(20)
    obs = obs_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert_valid_action(action, action_space)
    vec_env = DummyVecEnv([lambda: SpaceEnv(obs_space, action_space)] * 2)
    actions, _ = model.predict(vec_env.reset(), deterministic=False)
    assert actions.shape == (2, 2)
    assert all(action_space.contains(action) for action in actions)


@pytest.mark.parametrize("obs_space", [spaces.Discrete(5), spaces.MultiDiscrete([3, 4]), spaces.MultiBinary(4)])
def test_predict_non_box_observation(obs_space):
    action_space = spaces.Discrete(2)
    model = REINFORCE(
        "MlpPolicy", SpaceEnv(obs_space, action_space), n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu"
    )
    obs = obs_space.sample()
    action, _ = model.predict(obs)
    assert action.shape == ()
    assert action_space.contains(action)
    batch = np.stack([obs_space.sample() for _ in range(5)])
    actions, _ = model.predict(batch)
    assert actions.shape == (5,)
