"""
Tabular Q-learning (Watkins, 1989; Watkins & Dayan, 1992), Sutton & Barto (2nd ed.) section 6.5.

Paper: https://link.springer.com/article/10.1007/BF00992698
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfQLearning = TypeVar("SelfQLearning", bound="QLearning")


class QLearning(TabularAlgorithm):
    """
    Tabular Q-learning: off-policy TD control. The behaviour is epsilon-greedy, the target is greedy:

    ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * (1 - terminated) * max_a' Q(s', a') - Q(s, a))``

    With every ``(s, a)`` visited infinitely often and step sizes with ``sum alpha = inf``, ``sum alpha^2 < inf``,
    ``Q`` converges to ``Q*`` whatever the behaviour policy (Watkins & Dayan, 1992); on the cliff world its greedy
    policy walks along the edge (optimal, while its epsilon-greedy behaviour falls in now and then).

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
        # chosen from the table as updated by the previous step
        return self._step_epsilon_greedy(states)

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        # the greedy target policy: max_a' Q(s', a'), whatever the next action will be
        return np.maximum.reduce(self._q[next_states], axis=1)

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
