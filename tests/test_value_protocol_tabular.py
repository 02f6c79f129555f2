"""
The value-estimate protocol of the tabular methods: ``action_value(observations, actions)`` is the table's
``Q(s_i, a_i)`` of a batch as a ``VecEnv`` gives it, with the actions as the env receives them.
"""

from typing import Any

import numpy as np
import pytest
from helpers.envs import ShiftedSpacesEnv
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.tabular.td import TabularAlgorithm

ALGOS = [QLearning, SARSA, ExpectedSARSA]


def trained(algo: type[TabularAlgorithm], env: Any, n_steps: int = 2000) -> TabularAlgorithm:
    # (optimistic initial values: the entries move away from 1 and differ)
    kwargs: dict[str, Any] = dict(learning_rate=0.2, gamma=0.9, exploration_fraction=0.5, policy_kwargs=dict(initial_q=1.0))
    model = algo("TabularPolicy", env, seed=0, **kwargs)
    return model.learn(n_steps)


@pytest.mark.parametrize("algo", ALGOS)
def test_action_value_is_the_table_entry(algo):
    env = make_vec_env("FrozenLake-v1", n_envs=4, seed=0)
    model = trained(algo, env)
    table = model.q_values(np.arange(16))
    assert len(np.unique(table)) > 16
    states = np.array([0, 4, 4, 14, 15, 1])
    actions = np.array([1, 0, 3, 2, 0, 1])
    values = model.action_value(states, actions)
    assert values.shape == (6,) and values.dtype == np.float64
    np.testing.assert_array_equal(values, table[states, actions])
    # a batch of a VecEnv and the greedy actions predict() gives for it: max_a Q(s, a)
    observations = env.reset()
    greedy, _ = model.predict(observations, deterministic=True)
    np.testing.assert_array_equal(model.action_value(observations, greedy), table[observations].max(axis=1))
    # one observation and one action: a batch of 1
    assert model.action_value(4, 3).shape == (1,)
    assert model.action_value(4, 3)[0] == table[4, 3]


@pytest.mark.parametrize("algo", ALGOS)
def test_action_value_takes_the_env_actions(algo):
    # the env's integers, start offsets included: Discrete(3, start=10) states, Discrete(2, start=-1) actions
    model = trained(algo, make_vec_env(ShiftedSpacesEnv, n_envs=2, seed=0), n_steps=1000)
    table = model.q_values([10, 11, 12])
    assert table[1, 0] > table[1, 1]  # action -1 in state 11 is rewarded
    values = model.action_value(np.array([10, 11, 11, 12]), np.array([-1, -1, 0, 0]))
    np.testing.assert_array_equal(values, [table[0, 0], table[1, 0], table[1, 1], table[2, 1]])
    actions, _ = model.predict(np.array([10, 11, 12]), deterministic=True)
    np.testing.assert_array_equal(model.action_value(np.array([10, 11, 12]), actions), table.max(axis=1))


@pytest.mark.parametrize("algo", ALGOS)
def test_action_value_rejects_what_the_env_would_not_take(algo):
    model = trained(algo, make_vec_env(ShiftedSpacesEnv, n_envs=2, seed=0), n_steps=100)
    # actions outside Discrete(2, start=-1): 1 would be a wrong entry, -2 would wrap to the last one
    for actions in ([1, 0], [-2, 0]):
        with pytest.raises(ValueError, match="Expected one action"):
            model.action_value(np.array([10, 11]), np.array(actions))
    with pytest.raises(ValueError, match="Expected one action"):
        model.action_value(np.array([10, 11]), np.array([0]))
    with pytest.raises(ValueError, match="not all in the observation space"):
        model.action_value(np.array([10, 13]), np.array([0, 0]))
