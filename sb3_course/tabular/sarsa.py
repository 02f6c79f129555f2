"""
Tabular SARSA (Rummery & Niranjan, 1994; named by Sutton, 1996), Sutton & Barto (2nd ed.) section 6.4.

Paper: https://www.researchgate.net/publication/2500611_On-Line_Q-Learning_Using_Connectionist_Systems
"""

from typing import TypeVar

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.tabular.td import TabularAlgorithm

SelfSARSA = TypeVar("SelfSARSA", bound="SARSA")


class SARSA(TabularAlgorithm):
    """
    Tabular SARSA: on-policy TD control. The target uses the action ``a'`` that the epsilon-greedy policy
    actually takes next, so the table learns the value of the behaviour policy itself:

    ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * (1 - terminated) * Q(s', a') - Q(s, a))``

    As in Sutton & Barto's box, ``a'`` is drawn from ``s'`` *before* ``Q(s, a)`` is updated and is the action taken
    at the next step; where the episode was cut by a time limit, ``a'`` is drawn in the final state for the
    bootstrap and a fresh action in the reset state. With a constant epsilon, SARSA learns the best
    *epsilon-greedy* policy: on the cliff world, a path away from the edge (its exploration would fall in).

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

    # the constructor and "TabularPolicy" alias are TabularAlgorithm's. a' of every env, drawn by the last update in
    # the states _next_states (None: draw fresh actions)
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
            return self._epsilon_greedy(states)
        # a' was drawn in s' by the last update (the same array as the current states unless a time limit cut
        # an episode: the fast path of every other step)
        if states is self._next_states:
            return self._next_actions
        # draw afresh where the env is elsewhere now (the reset state after a time limit, or a reset env)
        elsewhere = states != self._next_states
        if not elsewhere.any():
            return self._next_actions
        actions = self._next_actions.copy()
        actions[elsewhere] = self._epsilon_greedy(states[elsewhere])
        return actions

    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        # a' ~ epsilon-greedy(s'), drawn before the update and taken at the next step (on-policy target)
        self._next_actions = self._step_epsilon_greedy(next_states)
        self._next_states = next_states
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
