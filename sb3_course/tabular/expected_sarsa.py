"""
Tabular Expected SARSA (van Seijen, van Hasselt, Whiteson & Wiering, 2009), Sutton & Barto (2nd ed.) section 6.6.

Paper: https://doi.org/10.1109/ADPRL.2009.4927542
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfExpectedSARSA = TypeVar("SelfExpectedSARSA", bound="ExpectedSARSA")


class ExpectedSARSA(TabularAlgorithm):
    """
    Tabular Expected SARSA: SARSA's on-policy target with the next action averaged out under the epsilon-greedy
    policy ``pi`` instead of sampled, which removes the variance of ``a'``:

    ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * (1 - terminated) * sum_a' pi(a'|s') Q(s', a') - Q(s, a))``

    with ``sum_a' pi(a'|s') Q(s', a') = (1 - epsilon) max_a' Q(s', a') + epsilon * mean_a' Q(s', a')``.
    With epsilon = 0 it is Q-learning.

    The loop, the vectorised update of the ``n_envs`` transitions of a step and the handling of time limits are
    those of :class:`~sb3_course.tabular.td.TabularAlgorithm`.

    :param policy: The policy model to use (``"TabularPolicy"``)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Step size ``alpha``, a float or a schedule of the progress remaining (from 1 to 0)
    :param gamma: Discount factor
    :param exploration_fraction: Fraction of the training over which epsilon decreases linearly (0: ``epsilon`` is
        ``exploration_final_eps`` from the start)
    :param exploration_initial_eps: Initial probability of a random action
    :param exploration_final_eps: Final probability of a random action
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (``initial_q``)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Ignored: the table lives on the CPU (see :class:`~sb3_course.tabular.td.TabularAlgorithm`)
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    # the constructor, "TabularPolicy" alias and loop are TabularAlgorithm's: only the targets differ

    def _behaviour_actions(self, states: np.ndarray) -> np.ndarray:
        return self._step_epsilon_greedy(states)

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        q_next = self._q[next_states]
        epsilon = self.exploration_rate
        # expectation of Q(s', a') under this step's epsilon-greedy policy: (1 - eps) max + eps mean (in place)
        expected = np.maximum.reduce(q_next, axis=1)
        expected *= 1.0 - epsilon
        mean = np.add.reduce(q_next, axis=1)
        mean *= epsilon / self._n_actions
        expected += mean
        return expected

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
