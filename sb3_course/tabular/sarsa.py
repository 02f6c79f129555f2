"""
Tabular SARSA (Rummery & Niranjan, 1994; named by Sutton, 1996), Sutton & Barto (2nd ed.) section 6.4.

Paper: https://www.researchgate.net/publication/2500611_On-Line_Q-Learning_Using_Connectionist_Systems
Docs: docs/algorithms/tabular.md
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfSARSA = TypeVar("SelfSARSA", bound="SARSA")


class SARSA(TabularAlgorithm):
    """
    Tabular SARSA: on-policy TD control. The target uses the action ``a'`` that the epsilon-greedy policy actually
    takes next, so the table learns the value of the behaviour policy itself,

    ``B(s') = Q(s', a')`` with ``a' ~ epsilon-greedy(Q(s', .))``

    As in Sutton & Barto's box, ``a'`` is drawn in ``s'`` before ``Q(s, a)`` is updated and is the action taken at
    the next step (a fresh one where a time limit cut the episode and the env is in its reset state). With a constant
    epsilon, SARSA learns the best *epsilon-greedy* policy: on the cliff world, a path away from the edge.

    The parameters are those of :class:`~sb3_course.tabular.td.TabularAlgorithm`.
    """

    # a' of every env, drawn by the last update in the states _next_states (None: draw fresh actions)
    _next_actions: np.ndarray | None = None
    _next_states: np.ndarray | None = None

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if reset_num_timesteps or self._last_obs is None:
            # the envs will be reset (maybe other envs, after load): no a' to go on with
            self._next_actions, self._next_states = None, None
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _behaviour_actions(self, states: np.ndarray) -> np.ndarray:
        if self._next_actions is None:
            return self._epsilon_greedy(self._q[states])
        # a' drawn in s' by the last update; a fresh draw where the env is elsewhere now (reset after a time limit)
        if states is self._next_states:
            # the same array unless a time limit cut an episode (no comparison then: docs/benchmarks.md, "The per-step tricks")
            return self._next_actions
        elsewhere = states != self._next_states
        if not elsewhere.any():
            return self._next_actions
        actions = self._next_actions.copy()
        actions[elsewhere] = self._epsilon_greedy(self._q[states[elsewhere]])
        return actions

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        # a' ~ epsilon-greedy(s') (greedy ties broken at random), drawn before the update and taken at the next step
        self._next_actions, self._next_states = self._step_epsilon_greedy(next_states), next_states
        return self._q[next_states, self._next_actions]

    def learn(
        self: SelfSARSA,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str = "SARSA",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSARSA:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
