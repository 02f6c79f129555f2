"""
Tabular Expected SARSA (van Seijen, van Hasselt, Whiteson & Wiering, 2009), Sutton & Barto (2nd ed.) section 6.6.

Paper: https://doi.org/10.1109/ADPRL.2009.4927542
Docs: docs/algorithms/tabular.md
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfExpectedSARSA = TypeVar("SelfExpectedSARSA", bound="ExpectedSARSA")


class ExpectedSARSA(TabularAlgorithm):
    """
    Tabular Expected SARSA: SARSA's on-policy target with the next action averaged out under the epsilon-greedy
    policy ``pi`` instead of sampled, which removes the variance of ``a'``,

    ``B(s') = sum_a' pi(a'|s') Q(s', a') = (1 - epsilon) max_a' Q(s', a') + epsilon mean_a' Q(s', a')``

    with this step's epsilon. With epsilon = 0 it is Q-learning. The behaviour breaks greedy ties at random, which
    splits the greedy share ``1 - epsilon`` among the maximisers: the expectation is the same, ``max_a' Q(s', a')``
    whichever maximiser is taken.

    The parameters are those of :class:`~sb3_course.tabular.td.TabularAlgorithm`.
    """

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        q_next, epsilon = self._q[next_states], self.exploration_rate
        # the expectation of Q(s', a') under epsilon-greedy: (1 - eps) max_a' Q(s', a') + (eps / n) sum_a' Q(s', a')
        # (ties broken at random or not: every maximiser is worth max_a' Q(s', a'))
        return (1.0 - epsilon) * q_next.max(axis=1) + epsilon / self._n_actions * q_next.sum(axis=1)

    def learn(
        self: SelfExpectedSARSA,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str = "ExpectedSARSA",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfExpectedSARSA:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
