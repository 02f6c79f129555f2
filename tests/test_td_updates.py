"""
The TD update of the tabular methods against the textbook: a hand-worked step with duplicate (s, a) pairs, a run replayed
through the sequential update, SARSA's a', and the bootstrap B(s') after a truncation, a termination and an infinite
horizon; greedy acting that breaks ties at random, seeded, and the bounded plan of its draws.
"""

from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import TABULAR, tabular_model
from helpers.callbacks import Recorder
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_course import SARSA, QLearning
from sb3_course.tabular.plan import MAX_PLANNED_DRAWS, PLAN_STEPS, plan_steps


class ChainEnv(gym.Env):
    """
    ``s = 0, 1, 2, ...``: every step (either action) moves to ``s + 1`` with reward 1; after ``length`` steps the episode
    terminates (``terminate=True``) or is truncated by a time limit. The final observation (``length``) differs from
    the reset one (0).
    """

    def __init__(self, length: int = 3, terminate: bool = False, n_states: int | None = None):
        # n_states: observe s modulo n_states (1: a single state)
        self.n_states = length + 1 if n_states is None else n_states
        self.observation_space = spaces.Discrete(self.n_states)
        self.action_space = spaces.Discrete(2)
        self.length, self.terminate = length, terminate
        self.s = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = 0
        return self.s, {}

    def step(self, action: int):
        self.s += 1
        done = self.s == self.length
        return self.s % self.n_states, 1.0, done and self.terminate, done and not self.terminate, {}


def test_duplicates_move_a_pair_by_the_mean_td_error():
    model = tabular_model(QLearning, n_envs=1, gamma=0.5)
    model.learn(0)
    model._q[:] = 0.0
    model._q[5] = [1.0, 2.0, 0.0, 0.0]
    model._alpha = 0.5
    states, actions = np.array([0, 0, 0, 1]), np.array([2, 2, 2, 3])
    rewards = np.array([1.0, 0.0, 2.0, 4.0], dtype=np.float32)
    next_states = np.array([5, 5, 5, 5])
    terminated = np.array([False, True, False, False])
    td_errors = model.train(states, actions, rewards, next_states, terminated)
    # targets r + 0.5 * max Q(5) = 2, 0 (terminated), 3 and 5
    np.testing.assert_allclose(td_errors, [2.0, 0.0, 3.0, 5.0])
    # (0, 2) moved once by alpha * mean(2, 0, 3), (1, 3) by alpha * 5
    assert model._q[0, 2] == pytest.approx(0.5 * 5 / 3)
    assert model._q[1, 3] == pytest.approx(2.5)
    assert np.count_nonzero(model._q) == 4
    # the parameter shares the memory of the numpy table
    assert model.policy.q_table[0, 2].item() == pytest.approx(0.5 * 5 / 3)


@pytest.mark.parametrize("algo", TABULAR)
def test_one_env_is_the_textbook_update(algo: type[BaseAlgorithm]) -> None:
    # replay the transitions of a run through the textbook's sequential update: the same table comes out
    env = make_vec_env("FrozenLake-v1", n_envs=1, seed=3)
    model = tabular_model(algo, env, learning_rate=0.3, gamma=0.9, exploration_fraction=1.0)
    recorder = Recorder("states", "actions", "rewards", "next_states", "terminated")

    class Epsilon(BaseCallback):
        model: Any

        def _on_step(self) -> bool:
            recorder.records[-1]["epsilon"] = self.model.exploration_rate
            recorder.records[-1]["next_action"] = np.array(getattr(self.model, "_next_actions", None), copy=True)
            return True

    model.learn(3000, callback=[recorder, Epsilon()])
    q = np.zeros((16, 4))
    for record in recorder.records:
        s, a, r = int(record["states"][0]), int(record["actions"][0]), float(record["rewards"][0])
        # (terminated is None when no episode ended at this step)
        terminated = record["terminated"].item() is not None and bool(record["terminated"][0])
        s_next = int(record["next_states"][0])
        if algo is QLearning:
            bootstrap = q[s_next].max()
        elif algo is SARSA:
            bootstrap = q[s_next, int(record["next_action"][0])]
        else:
            eps = record["epsilon"]
            bootstrap = (1 - eps) * q[s_next].max() + eps * q[s_next].mean()
        target = r + (0.0 if terminated else 0.9 * bootstrap)
        q[s, a] += 0.3 * (target - q[s, a])
    np.testing.assert_allclose(model.q_values(np.arange(16)), q, atol=1e-12)


def test_sarsa_takes_the_action_of_its_target() -> None:
    model = tabular_model(SARSA, "FrozenLake-v1", n_envs=4, exploration_fraction=1.0)
    recorder = Recorder("actions", "dones")

    class NextActions(BaseCallback):
        model: Any

        def _on_step(self) -> bool:
            recorder.records[-1]["next_actions"] = np.copy(self.model._next_actions)
            return True

    model.learn(2000, callback=[recorder, NextActions()])
    checked = 0
    for before, after in zip(recorder.records[:-1], recorder.records[1:], strict=True):
        running = ~before["dones"]
        # the a' of the target is the action taken at the next step (where the episode goes on)
        np.testing.assert_array_equal(after["actions"][running], before["next_actions"][running])
        checked += running.sum()
    assert checked > 1000


@pytest.mark.parametrize("algo", TABULAR)
def test_truncation_bootstraps_the_final_state(algo):
    # the final state 3 is never acted in: Q(3, .) keeps initial_q = 10 and Q(2, .) -> 1 + gamma * 10
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(ChainEnv(3), max_episode_steps=3)] * 2)
    model = tabular_model(algo, env, gamma=0.5, learning_rate=0.5, policy_kwargs=dict(initial_q=10.0))
    model.learn(600)
    q = model.q_values([0, 1, 2, 3])
    np.testing.assert_allclose(q[:, 0], [3.0, 4.0, 6.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(q[:, 1], [3.0, 4.0, 6.0, 10.0], atol=1e-6)
    # (bootstrapping from the reset observation 0 instead would give Q = 2 everywhere)


@pytest.mark.parametrize("algo", TABULAR)
def test_termination_is_not_bootstrapped(algo):
    env = DummyVecEnv([lambda: ChainEnv(3, terminate=True)] * 2)
    model = tabular_model(algo, env, gamma=0.5, learning_rate=0.5, policy_kwargs=dict(initial_q=10.0))
    model.learn(600)
    np.testing.assert_allclose(model.q_values([0, 1, 2])[:, 0], [1.75, 1.5, 1.0], atol=1e-6)


@pytest.mark.parametrize("algo", TABULAR)
def test_infinite_horizon(algo):
    # one state, reward 1, never terminates, cut by a time limit of 5 steps: the value is the infinite-horizon
    # 1 / (1 - gamma) = 10 (SB3's test_infinite_horizon), not the 5-step return 4.1
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(ChainEnv(10**9, n_states=1), max_episode_steps=5)] * 4)
    model = tabular_model(algo, env, gamma=0.9, learning_rate=0.5)
    model.learn(4000)
    np.testing.assert_allclose(model.q_values(0), 10.0, rtol=1e-3)


@pytest.mark.parametrize("algo", TABULAR)
def test_greedy_ties_are_broken_at_random(algo: type[BaseAlgorithm]) -> None:
    # epsilon 0: every action is greedy. FrozenLake's table stays all zero until the goal is reached, a tie of the
    # 4 actions everywhere: the first best action would be action 0 (left) at every step
    def run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        model = tabular_model(
            algo, n_envs=4, exploration_initial_eps=0.0, exploration_final_eps=0.0, exploration_fraction=0.0, seed=seed
        )
        recorder = Recorder("actions", "rewards")
        model.learn(2000, callback=recorder)
        return recorder.stacked("actions"), recorder.stacked("rewards"), model.q_values(np.arange(16))

    actions, rewards, table = run(seed=0)
    # every action about as often while the table is all zero, before the first reward
    tied = actions[: rewards.nonzero()[0][0]]
    shares = np.bincount(tied, minlength=4) / len(tied)
    # (measured, seed 0: 268 actions, shares 0.24 / 0.26 / 0.28 / 0.22, Q-learning and Expected SARSA; SARSA 917 actions)
    assert len(tied) > 100 and (shares > 0.15).all(), (len(tied), shares)
    # seeded: the same seed gives the same run, another seed another one
    same_actions, _, same_table = run(seed=0)
    np.testing.assert_array_equal(same_actions, actions)
    np.testing.assert_array_equal(same_table, table)
    assert not np.array_equal(run(seed=1)[0], actions)
    # predict: deterministic=True keeps the first best action, deterministic=False breaks the ties at random too
    fresh = tabular_model(algo, exploration_initial_eps=0.0, exploration_final_eps=0.0)
    states = np.zeros(400, dtype=np.int64)
    assert (fresh.predict(states, deterministic=True)[0] == 0).all()
    assert set(fresh.predict(states, deterministic=False)[0].tolist()) == {0, 1, 2, 3}


def test_plan_halves_for_many_envs_and_actions() -> None:
    # 256 steps of 1000 envs x 300 actions would be 77M draws: the plan is halved to hold at most MAX_PLANNED_DRAWS
    n_envs, n_actions = 1000, 300
    model = SimpleNamespace(
        n_envs=n_envs,
        _n_actions=n_actions,
        num_timesteps=0,
        _total_timesteps=10**6,
        exploration_schedule=lambda _: 0.1,
        lr_schedule=lambda _: 0.1,
    )
    steps = list(plan_steps(model, PLAN_STEPS))
    assert len(steps) == PLAN_STEPS // 2**7 == 2
    assert 2 * n_envs * (n_actions + 2) <= MAX_PLANNED_DRAWS < 4 * n_envs * (n_actions + 2)
    for _, epsilon, alpha, (explore, random_actions, (flat, actions, row_starts)) in steps:
        assert (epsilon, alpha) == (0.1, 0.1) and explore.shape == random_actions.shape == row_starts.shape == (n_envs,)
        # each env's random order is a permutation of the actions, and flat indexes it in a (n_envs, n_actions) array
        orders = actions.reshape(n_envs, n_actions)
        np.testing.assert_array_equal(np.sort(orders, axis=1), np.tile(np.arange(n_actions), (n_envs, 1)))
        np.testing.assert_array_equal(flat, orders + row_starts[:, None])
