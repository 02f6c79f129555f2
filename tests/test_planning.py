"""
Exact planning (sb3_course.planning): value and policy iteration against each other, against the lecture's grid world
and against Sutton & Barto's worked example. The dynamic-programming solutions are the oracle of test_ground_truth.py.
"""

import gymnasium as gym
import numpy as np
import pytest

import sb3_course  # noqa: F401  (registers GridWorld-v0)
from sb3_course.envs import GridWorldEnv
from sb3_course.planning import TabularMDP, policy_evaluation, policy_iteration, value_iteration

# (env id, kwargs, gamma): PI with gamma=1 needs every policy it meets to end the episode (not true on FrozenLake)
PLANNING_CASES = [
    ("GridWorld-v0", {}, 1.0),
    ("FrozenLake-v1", {}, 0.99),
    ("FrozenLake-v1", {"is_slippery": False}, 0.9),
    ("FrozenLake8x8-v1", {}, 0.99),
    ("CliffWalking-v1", {}, 1.0),
    ("CliffWalking-v1", {}, 0.9),
    ("Taxi-v4", {}, 0.99),
]


@pytest.mark.parametrize(("env_id", "kwargs", "gamma"), PLANNING_CASES)
def test_value_and_policy_iteration_agree(env_id, kwargs, gamma):
    env = gym.make(env_id, **kwargs)
    vi = value_iteration(env, gamma=gamma, tol=1e-12)
    pi = policy_iteration(env, gamma=gamma)
    mdp = TabularMDP.from_env(env)
    n_states, n_actions = mdp.n_states, mdp.n_actions
    for result in (vi, pi):
        assert result.v.shape == (n_states,) and result.q.shape == (n_states, n_actions)
        assert result.policy.shape == (n_states,) and result.policy.dtype.kind == "i"
        # V = max_a Q, and the policy is greedy
        np.testing.assert_allclose(result.v, result.q.max(axis=1), atol=1e-9)
        np.testing.assert_allclose(result.q[np.arange(n_states), result.policy], result.v, atol=1e-9)
    scale = max(1.0, float(np.abs(vi.v).max()))
    np.testing.assert_allclose(vi.v, pi.v, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(vi.q, pi.q, rtol=0, atol=1e-8 * scale)
    # the policies may break ties differently, but each is optimal for the other's Q
    np.testing.assert_allclose(pi.q[np.arange(n_states), vi.policy], pi.v, atol=1e-8 * scale)
    # and the exact value of the VI policy is V*
    np.testing.assert_allclose(policy_evaluation(mdp, vi.policy, gamma), pi.v, atol=1e-8 * scale)
    assert pi.n_iterations >= 2 and vi.n_iterations >= 2


def test_grid_world_optimal_values_are_minus_the_distance():
    result = value_iteration("GridWorld-v0", gamma=1.0)
    rows, cols = np.divmod(np.arange(16), 4)
    # Manhattan distance to the nearest of the two terminal corners (0, 0) and (3, 3)
    distance = np.minimum(rows + cols, (3 - rows) + (3 - cols))
    np.testing.assert_array_equal(result.v, -distance)
    assert policy_iteration("GridWorld-v0", gamma=1.0).v.tolist() == (-distance).tolist()
    # 5 x 5 too (terminals (0, 0) and (4, 4))
    rows, cols = np.divmod(np.arange(25), 5)
    np.testing.assert_array_equal(
        value_iteration(GridWorldEnv(size=5), gamma=1.0).v, -np.minimum(rows + cols, 8 - rows - cols)
    )


def test_grid_world_random_policy_is_sutton_barto_figure_4_1():
    uniform = np.full((16, 4), 0.25)
    v = policy_evaluation("GridWorld-v0", uniform, gamma=1.0)
    expected = [[0, -14, -20, -22], [-14, -18, -20, -20], [-20, -20, -18, -14], [-22, -20, -14, 0]]
    np.testing.assert_allclose(v.reshape(4, 4), expected, atol=1e-9)


def test_frozen_lake_optimum_matches_gymnasium():
    # gymnasium's registry notes "optimum = 0.74" for FrozenLake-v1 (100-step limit); without the limit it is 14/17
    mdp = TabularMDP.from_env("FrozenLake-v1")
    result = value_iteration(mdp, gamma=1.0, tol=1e-12)
    assert mdp.initial_distribution @ result.v == pytest.approx(14 / 17, abs=1e-9)
    states = np.arange(mdp.n_states)
    v = np.zeros(mdp.n_states)
    for _ in range(100):
        v = mdp.rewards[states, result.policy] + mdp.transitions[states, result.policy] @ v
    assert mdp.initial_distribution @ v == pytest.approx(0.74, abs=0.005)


def test_tabular_mdp_tensors():
    mdp = TabularMDP.from_env("FrozenLake-v1")
    assert mdp.transitions.shape == (16, 4, 16) and mdp.rewards.shape == (16, 4)
    # terminating outcomes are left out of the transitions: rows sum to P(not terminated)
    row_sums = mdp.transitions.sum(axis=2)
    assert np.all(row_sums <= 1 + 1e-12) and np.all(row_sums >= 0)
    # from a hole (5) nothing continues; from the start (0) nothing terminates
    assert row_sums[5].tolist() == [0, 0, 0, 0] and row_sums[0] == pytest.approx(np.ones(4))
    # reward 1 only when entering the goal (15) from 14 (or 11): r(14, a) = P(goal | 14, a)
    assert mdp.rewards[14].tolist() == pytest.approx([0.0, 1 / 3, 1 / 3, 1 / 3])
    assert mdp.initial_distribution.tolist() == [1.0] + [0.0] * 15
    # states where an agent acts: not the 4 holes nor the goal
    assert mdp.reachable_states().sum() == 11
    cliff = TabularMDP.from_env("CliffWalking-v1")
    # not the 10 cliff cells nor the goal
    assert cliff.reachable_states().sum() == 48 - 10 - 1
    assert not cliff.reachable_states()[37:47].any()


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0"])
def test_planning_needs_a_transition_table(env_id):
    for solve in (value_iteration, policy_iteration):
        with pytest.raises(ValueError, match=rf"{env_id} has no transition table.*`P` attribute"):
            solve(gym.make(env_id), gamma=0.9)


def test_invalid_gamma():
    with pytest.raises(ValueError, match=r"Invalid gamma=1.5: expected a float in \[0, 1\]"):
        value_iteration("GridWorld-v0", gamma=1.5)
    with pytest.raises(ValueError, match="Invalid gamma"):
        policy_iteration("GridWorld-v0", gamma=-0.1)


def test_policy_evaluation_of_a_policy_that_never_ends():
    # "left" forever from the left column never reaches a terminal corner: no value with gamma = 1
    with pytest.raises(ValueError, match="never ends the episode"):
        policy_evaluation("GridWorld-v0", np.full(16, 1), gamma=1.0)
    # with gamma < 1 it is -1 / (1 - gamma) in the left column except the terminal corner and the cell next to it
    v = policy_evaluation("GridWorld-v0", np.full(16, 1), gamma=0.5)
    assert v[[4, 8, 12]].tolist() == pytest.approx([-2.0, -2.0, -2.0])
    assert v[1] == -1.0 and v[0] == 0.0


def test_value_iteration_gives_up():
    with pytest.raises(RuntimeError, match="did not converge in 3 sweeps"):
        value_iteration("FrozenLake-v1", gamma=0.99, max_iterations=3)
