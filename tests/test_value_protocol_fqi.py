"""
FQI answers the value-estimate protocol itself: ``action_value(observations, actions)`` is ``Q(s_i, a_i)`` of the
current iterate, for a batch as a VecEnv gives it and actions as the env receives them (Box: in its bounds).
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI
from sb3_course.common.value_estimates import ActionValueModel

TINY = dict(learning_starts=0, train_freq=32, n_iterations=1, gradient_steps=4, batch_size=16, seed=0)


class AsymmetricBoxEnv(gym.Env):
    """Box actions with asymmetric bounds, so that a missing or wrong scaling to [-1, 1] shows."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = spaces.Box(low=np.array([0.0, -2.0], dtype=np.float32), high=np.array([4.0, 2.0], dtype=np.float32))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), float(np.sum(action)), False, False, {}


def test_discrete_against_q_values():
    model = FQI("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[16]), **TINY)
    model.learn(64)
    assert isinstance(model, ActionValueModel)
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    actions = np.array([0, 1, 1, 0, 1, 0])
    values = model.action_value(obs, actions)
    assert values.shape == (6,) and np.issubdtype(values.dtype, np.floating)
    np.testing.assert_array_equal(values, model.q_values(obs)[np.arange(6), actions])
    # by hand, from the Q-network itself
    with th.no_grad():
        by_hand = model.policy.q_net(th.as_tensor(obs)).numpy()[np.arange(6), actions]
    np.testing.assert_allclose(values, by_hand, rtol=1e-6)
    # actions as a column, as some callers hold them
    np.testing.assert_array_equal(model.action_value(obs, actions.reshape(-1, 1)), values)


def test_discrete_vec_env_batch():
    """The batch a VecEnv returns, with the actions predict() gives for it."""
    model = FQI("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[16]), **TINY)
    env = make_vec_env("CartPole-v1", n_envs=3, seed=1)
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(model.action_value(obs, actions), model.q_values(obs).max(axis=1))


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "asymmetric"])
def test_box_against_the_critic(env_id):
    env = AsymmetricBoxEnv() if env_id == "asymmetric" else env_id
    model = FQI("MlpPolicy", env, policy_kwargs=dict(net_arch=[16], cem_population=8), **TINY)
    model.learn(64)
    assert isinstance(model, ActionValueModel)
    rng = np.random.default_rng(0)
    obs_dim = model.observation_space.shape[0]  # type: ignore[index]
    low, high = model.action_space.low, model.action_space.high  # type: ignore[attr-defined]
    obs = rng.uniform(-1.0, 1.0, size=(7, obs_dim)).astype(np.float32)
    actions = rng.uniform(low, high, size=(7, len(low))).astype(np.float32)
    values = model.action_value(obs, actions)
    assert values.shape == (7,) and np.issubdtype(values.dtype, np.floating)
    # by hand: the critic takes the actions scaled to [-1, 1]
    scaled = 2.0 * (actions - low) / (high - low) - 1.0
    with th.no_grad():
        by_hand = model.policy.q_value(th.as_tensor(obs), th.as_tensor(scaled)).numpy()
        critic = model.policy.q_net(th.as_tensor(obs), th.as_tensor(scaled))[0].flatten().numpy()
    np.testing.assert_allclose(values, by_hand, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(values, critic, rtol=1e-5, atol=1e-6)
