"""Dense tensors of a finite MDP, built once from the toy-text ``P`` table of a gymnasium env."""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def _env_name(env: gym.Env) -> str:
    spec = getattr(env, "spec", None)
    return spec.id if spec is not None else type(env.unwrapped).__name__


@dataclass(frozen=True)
class TabularMDP:
    """
    A finite MDP as dense numpy arrays, for exact planning.

    The episode ends with the outcomes flagged ``terminated`` in ``P``: their probability mass is left out of
    ``transitions`` (nothing is bootstrapped after a true termination), so that for any value vector ``v``::

        Q(s, a) = rewards[s, a] + gamma * (transitions[s, a] @ v)
                = sum_{(p, s', r, d) in P[s][a]} p * (r + gamma * (1 - d) * v(s'))

    Time limits (``TimeLimit``) are not part of the MDP: its values are the infinite-horizon ones, which is what
    a learner that bootstraps at truncation converges to.

    :param transitions: ``P(s', not terminated | s, a)``, shape ``(n_states, n_actions, n_states)``; rows sum to
        ``1 - P(terminated | s, a)``
    :param rewards: expected immediate reward ``r(s, a) = sum p * r`` over all outcomes, ``(n_states, n_actions)``
    :param initial_distribution: ``mu_0(s)``, the distribution of the first state, ``(n_states,)``
    :param name: the env it was built from (for messages)
    """

    transitions: np.ndarray
    rewards: np.ndarray
    initial_distribution: np.ndarray
    name: str = "MDP"

    @property
    def n_states(self) -> int:
        return self.rewards.shape[0]

    @property
    def n_actions(self) -> int:
        return self.rewards.shape[1]

    @classmethod
    def from_env(cls, env: gym.Env | str) -> "TabularMDP":
        """
        Read the toy-text ``P`` table of an env: ``P[s][a] = [(probability, next_state, reward, terminated), ...]``.

        :param env: a gymnasium env (wrappers allowed: ``env.unwrapped.P`` is read) or an env id
        :return: the MDP
        :raises ValueError: when the env has no ``P`` table or its spaces are not ``Discrete``
        """
        if isinstance(env, str):
            env = gym.make(env)
        name = _env_name(env)
        unwrapped = env.unwrapped
        table = getattr(unwrapped, "P", None)
        obs_space, action_space = unwrapped.observation_space, unwrapped.action_space
        if (
            not isinstance(table, dict)
            or not isinstance(obs_space, spaces.Discrete)
            or not isinstance(action_space, spaces.Discrete)
        ):
            raise ValueError(
                f"{name} has no transition table: exact planning needs an env whose unwrapped env has Discrete "
                "observation and action spaces and a toy-text `P` attribute, "
                "P[s][a] = [(probability, next_state, reward, terminated), ...] (as FrozenLake-v1, CliffWalking-v1, "
                f"Taxi-v4, GridWorld-v0); got {type(unwrapped).__name__} with observation space {obs_space}, "
                f"action space {action_space} and P={type(table).__name__}"
            )
        n_states, n_actions = int(obs_space.n), int(action_space.n)
        transitions = np.zeros((n_states, n_actions, n_states))
        rewards = np.zeros((n_states, n_actions))
        # built once, with a Python loop over the table (the planning sweeps are vectorised)
        for s in range(n_states):
            for a in range(n_actions):
                for probability, next_state, reward, terminated in table[s][a]:
                    rewards[s, a] += probability * reward
                    if not terminated:
                        transitions[s, a, next_state] += probability
        initial = getattr(unwrapped, "initial_state_distrib", None)
        if initial is None:
            initial = np.full(n_states, 1.0 / n_states)
        return cls(transitions, rewards, np.asarray(initial, dtype=np.float64), name)

    def reachable_states(self) -> np.ndarray:
        """
        The states where an agent acts: those reachable from ``mu_0`` by outcomes that do not end the episode
        (a state entered only by terminating outcomes, like FrozenLake's holes, or never entered, like the cliff
        cells of CliffWalking, is left out).

        :return: boolean mask, ``(n_states,)``
        """
        reachable = self.initial_distribution > 0
        successors = self.transitions.sum(axis=1) > 0
        while True:
            grown = reachable | successors[reachable].any(axis=0)
            if (grown == reachable).all():
                return reachable
            reachable = grown
