"""
Tabular Q-learning (Watkins, 1989; Watkins & Dayan, 1992), Sutton & Barto (2nd ed.) section 6.5.

Paper: https://link.springer.com/article/10.1007/BF00992698
Docs: docs/algorithms/tabular.md
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfQLearning = TypeVar("SelfQLearning", bound="QLearning")


class QLearning(TabularAlgorithm):
    """
    Tabular Q-learning: off-policy TD control. The behaviour is epsilon-greedy, the target greedy,

    ``B(s') = max_a' Q(s', a')``

    so ``Q`` converges to ``Q*`` whatever the behaviour policy, given every ``(s, a)`` visited infinitely often and
    step sizes with ``sum alpha = inf``, ``sum alpha^2 < inf`` (Watkins & Dayan, 1992). On the cliff world its greedy
    policy walks along the edge (optimal), while its epsilon-greedy behaviour falls in now and then.

    The parameters are those of :class:`~sb3_course.tabular.td.TabularAlgorithm`.
    """

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        # the greedy target policy: max_a' Q(s', a'), whatever the next action will be
        return self._q[next_states].max(axis=1)

    def learn(
        self: SelfQLearning,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str = "QLearning",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfQLearning:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
