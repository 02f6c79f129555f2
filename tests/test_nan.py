"""NaN / inf checks with REINFORCE, adapted from SB3's tests/test_vec_check_nan.py."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

from sb3_course import REINFORCE


class NanAfterEnv(gym.Env):
    """Finite observations, then a NaN (or inf) observation at step ``bad_step``."""

    def __init__(self, bad_step: int = 1_000_000, bad_value: float = np.nan, ep_length: int = 5):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.bad_step = bad_step
        self.bad_value = bad_value
        self.ep_length = ep_length
        self.n_steps = 0
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        self.n_steps += 1
        obs = np.full(2, float(action[0]), dtype=np.float32)
        if self.n_steps == self.bad_step:
            obs[0] = self.bad_value
        return obs, -float(action[0] ** 2), self.t >= self.ep_length, False, {}


def make_model(env, **kwargs) -> REINFORCE:
    return REINFORCE(
        "MlpPolicy", env, **{"n_episodes": 2, "policy_kwargs": dict(net_arch=[16]), "device": "cpu", "seed": 0, **kwargs}
    )


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_check_nan_observation(bad_value):
    env = VecCheckNan(DummyVecEnv([lambda: NanAfterEnv(bad_step=7, bad_value=bad_value)]), raise_exception=True)
    model = make_model(env)
    with pytest.raises(ValueError, match=r"nan|inf"):
        model.learn(100)
    assert model.num_timesteps == 6  # the 7th step raised before it was counted


def test_check_nan_action():
    """A broken policy (NaN weights) is caught by VecCheckNan before its action reaches the env."""
    env = VecCheckNan(DummyVecEnv([NanAfterEnv]), raise_exception=True)
    model = make_model(env)
    with th.no_grad():
        model.policy.action_net.bias.fill_(np.nan)
    with pytest.raises(ValueError, match="nan"):
        model.learn(20)
    assert env.venv.envs[0].n_steps == 0


def test_no_error_on_finite_input():
    env = VecCheckNan(DummyVecEnv([NanAfterEnv]), raise_exception=True)
    model = make_model(env)
    model.learn(30)
    assert model.num_timesteps == 30


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_finite_losses(baseline, env_id):
    env = make_vec_env(lambda: gym.make(env_id, max_episode_steps=25), n_envs=2, seed=0)
    model = make_model(env, baseline=baseline, normalize_advantage=True, ent_coef=0.01)
    model.learn(100)
    values = model.logger.name_to_value
    names = ["train/policy_loss", "train/entropy", "train/baseline", "train/grad_norm", "train/grad_var"]
    if baseline == "value":
        names.append("train/value_loss")
    for name in names:
        assert name in values, name
        assert np.isfinite(values[name]), (name, values[name])
    assert values["train/n_episodes"] >= 2
    for name, param in model.policy.named_parameters():
        assert th.isfinite(param).all(), name
