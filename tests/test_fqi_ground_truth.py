"""FQI against the exact answer: offline on FrozenLake-v1 4x4 from a dataset that covers every (s, a), Q = Q*."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_course import FQI
from sb3_course.planning import value_iteration
from sb3_course.wrappers import OneHotObservation

GAMMA = 0.9


def covering_dataset(env: gym.Env) -> ReplayBuffer:
    """One transition per (s, a) of the deterministic FrozenLake, straight from its P table, one-hot observations."""
    table = env.unwrapped.P  # type: ignore[attr-defined]
    n_states, n_actions = len(table), len(table[0])
    buffer = ReplayBuffer(n_states * n_actions, env.observation_space, env.action_space, device="cpu")
    eye = np.eye(n_states, dtype=np.float32)
    for state in range(n_states):
        for action in range(n_actions):
            ((probability, next_state, reward, terminated),) = table[state][action]
            assert probability == 1.0
            buffer.add(eye[state], eye[next_state], np.array([action]), np.array([reward]), np.array([terminated]), [{}])
    return buffer


def test_offline_fqi_recovers_q_star():
    env = OneHotObservation(gym.make("FrozenLake-v1", is_slippery=False))
    q_star = value_iteration(gym.make("FrozenLake-v1", is_slippery=False), gamma=GAMMA, tol=1e-12).q
    dataset = covering_dataset(env)
    assert dataset.full and dataset.size() == q_star.size
    model = FQI(
        "MlpPolicy",
        env,
        dataset=dataset,
        gamma=GAMMA,
        loss="mse",
        learning_rate=1e-2,
        batch_size=64,
        gradient_steps=300,
        # a linear function of the one-hot state is a table: Q* is representable exactly
        policy_kwargs=dict(net_arch=[]),
        seed=0,
        device="cpu",
    )
    # K = 50 fitted iterations of S = 300 steps (measured: max |Q - Q*| = 8.7e-8 with seed 0)
    model.learn(300 * 50)
    q = model.q_values(np.eye(16, dtype=np.float32))
    error = np.abs(q - q_star).max()
    assert error <= 0.02, f"max |Q - Q*| = {error:.4f}"
    assert model._n_iterations == 50


@pytest.mark.parametrize("n_iterations", [3])
def test_fqi_iterates_are_value_iteration(n_iterations: int):
    """With an exact fit each iteration, FQI's k-th iterate is value iteration's Q_k (from Q_0 = the initial net)."""
    env = OneHotObservation(gym.make("FrozenLake-v1", is_slippery=False))
    model = FQI(
        "MlpPolicy", env, dataset=covering_dataset(env), gamma=GAMMA, loss="mse", learning_rate=1e-2, batch_size=64,
        gradient_steps=300, policy_kwargs=dict(net_arch=[]), seed=0, device="cpu",
    )  # fmt: skip
    eye = np.eye(16, dtype=np.float32)
    q = model.q_values(eye)
    table = env.unwrapped.P  # type: ignore[attr-defined]
    for _ in range(n_iterations):
        # one Bellman optimality backup of the previous iterate, by hand
        expected = np.array([[r + GAMMA * (1 - d) * q[s2].max() for ((_, s2, r, d),) in table[s].values()] for s in range(16)])
        model.learn(300, reset_num_timesteps=False)
        q = model.q_values(eye)
        np.testing.assert_allclose(q, expected, atol=1e-3)
