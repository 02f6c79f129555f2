"""
The loop shared by the tabular TD control methods (Q-learning, SARSA, Expected SARSA), Sutton & Barto,
*Reinforcement Learning: An Introduction* (2nd ed.), chapter 6. The three differ only in the bootstrap value ``B(s')``.

Docs: docs/algorithms/tabular.md
"""

import math
from abc import abstractmethod
from collections.abc import Iterator
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import ConstantSchedule, LinearSchedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_course.common import finite
from sb3_course.common.checks import check_base_arguments, require_float, require_lr
from sb3_course.common.exploration import epsilon_greedy
from sb3_course.common.interrupt import closes_callbacks_on_error
from sb3_course.common.obs import final_observation, is_truncated
from sb3_course.common.random_state import SavesRandomState
from sb3_course.common.spaces import check_spaces
from sb3_course.common.value_estimates import q_of_actions
from sb3_course.tabular.plan import PLAN_STEPS, Exploration, PlannedStep, exploration_draws, greedy_actions, plan_steps
from sb3_course.tabular.policies import TabularPolicy

SelfTabularAlgorithm = TypeVar("SelfTabularAlgorithm", bound="TabularAlgorithm")

SUPPORTED_SPACES = (spaces.Discrete,)


class TabularAlgorithm(SavesRandomState, BaseAlgorithm):
    """
    Base of the tabular TD control methods: epsilon-greedy acting in each of the ``n_envs`` envs (greedy ties
    broken at random), then one TD update of the step's transitions towards the method's target,

    ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * (1 - terminated) * B(s') - Q(s, a))``

    where the bootstrap value ``B(s')`` is all a subclass defines. Episodes cut by a time limit are bootstrapped from
    their final state. A ``BaseAlgorithm`` with its own ``learn()``, as sb3-contrib's ARS: there is no replay buffer,
    rollout or optimizer. Notes: docs/algorithms/tabular.md

    :param policy: The policy model to use (``"TabularPolicy"``)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Step size ``alpha`` of the TD update, a float or a schedule of the progress remaining
        (from 1 to 0)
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
    :param device: Ignored: the table always lives on the CPU (its per-step updates are numpy index operations,
        which a GPU would only slow down); kept for SB3's signature (``load(..., device="auto")`` works)
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"TabularPolicy": TabularPolicy}
    policy: TabularPolicy
    exploration_schedule: Schedule
    exploration_rate: float
    # the numpy view of the policy's table and its flat view, attached by learn()
    _q: np.ndarray
    _q_flat: np.ndarray
    # this step's planned epsilon-greedy draws, set by _step
    _step_exploration: Exploration

    def __init__(
        self,
        policy: str | type[TabularPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 0.1,
        gamma: float = 0.99,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ):
        check_base_arguments(verbose, stats_window_size, policy_kwargs, seed, tensorboard_log)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device="cpu",  # the table is a CPU tensor shared with a numpy view
            support_multi_env=True,
            seed=seed,
            use_sde=False,  # not used: discrete actions
        )
        self.gamma = gamma
        self.exploration_fraction = exploration_fraction
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        # epsilon of the epsilon-greedy behaviour policy, updated at every step (and used by predict, as DQN's)
        self.exploration_rate = exploration_initial_eps
        self._check_hyperparameters()
        if _init_setup_model:
            self._setup_model()

    def _check_hyperparameters(self) -> None:
        for name in ("gamma", "exploration_fraction"):
            require_float(self, name, 0.0, 1.0)
        for name in ("exploration_initial_eps", "exploration_final_eps"):
            require_float(self, name, 0.0, 1.0, noun="probability")
        require_lr(self, "learning_rate")

    def _setup_model(self) -> None:
        check_spaces(self, SUPPORTED_SPACES, SUPPORTED_SPACES)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        if self.exploration_fraction > 0:
            self.exploration_schedule = LinearSchedule(
                self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
            )
        else:
            self.exploration_schedule = ConstantSchedule(self.exploration_final_eps)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self._n_actions = self.policy.n_actions
        self._observation_start = self.policy.observation_start
        self._action_start = self.policy.action_start
        # sum of squared TD errors since the last dump_logs(), and _n_updates then
        self._td_error_sum, self._n_updates_at_dump = 0.0, self._n_updates
        self._alpha = self.lr_schedule(1.0)
        self._plan: Iterator[PlannedStep] = iter(())

    def _excluded_save_params(self) -> list[str]:
        # _q and _q_flat are views of the policy's parameter (saved in policy.pth), re-attached at each learn(); the
        # plan and its current step belong to one learn() call
        return [*super()._excluded_save_params(), "_q", "_q_flat", "_plan", "_step_exploration"]

    def q_values(self, observations: int | np.ndarray | list[int]) -> np.ndarray:
        """
        The table's action values of some states.

        :param observations: one observation or a batch of them (integers of the observation space)
        :return: ``Q(s, .)``, shape ``(batch, n_actions)`` (batch 1 for a single observation)
        """
        obs = np.asarray(observations).reshape(-1)
        if not all(self.observation_space.contains(o) for o in obs.tolist()):
            raise ValueError(f"Observations {obs.tolist()} are not all in the observation space {self.observation_space}")
        with th.no_grad():
            return self.policy.q_values(th.as_tensor(obs, device=self.device)).cpu().numpy()

    def action_value(self, observations: int | np.ndarray | list[int], actions: int | np.ndarray | list[int]) -> np.ndarray:
        """
        The table's ``Q(s_i, a_i)`` (the value-estimate protocol of the callbacks).

        :param observations: a batch of observations as the env gives them (integers of the observation space)
        :param actions: the actions taken in them as the env receives them (integers of the action space, ``start``
            included)
        :return: ``Q(s_i, a_i)``, shape ``(batch,)``
        """
        q_values, actions = self.q_values(observations), np.asarray(actions).reshape(-1)
        if len(actions) != len(q_values) or not all(self.action_space.contains(a) for a in actions.tolist()):
            raise ValueError(f"Expected one action of {self.action_space} per observation, got {actions.tolist()}")
        return q_of_actions(q_values, actions, self._action_start)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The greedy action ``argmax_a Q(s, a)`` (the first best action on ties, as ``TabularPolicy``); with
        ``deterministic=False`` the epsilon-greedy action of the behaviour policy, as SB3's DQN: for each observation a
        random action with probability ``exploration_rate``, else a greedy one with ties broken at random.

        :param observation: the input observation (single or batched)
        :param state: not used (no recurrent state)
        :param episode_start: not used
        :param deterministic: greedy actions only
        :return: the actions and the (unused) state
        """
        # (the policy checks the observation's shape and gives the actions theirs)
        actions, state = self.policy.predict(observation, state, episode_start, deterministic)
        if deterministic:
            return actions, state
        acting = self._epsilon_greedy(self.q_values(np.asarray(observation).reshape(-1))) + self._action_start
        return acting.reshape(actions.shape), state

    def _epsilon_greedy(self, q_values: np.ndarray) -> np.ndarray:
        """
        :param q_values: ``Q(s, .)`` of any batch of states, ``(batch, n_actions)``
        :return: epsilon-greedy actions (table indices), greedy ties broken at random, with fresh draws (the per-step
            path uses the planned ones)
        """
        uniform = np.random.random((1, len(q_values), self._n_actions + 2))
        ((explore, random_actions, order),) = exploration_draws(uniform, self.exploration_rate, self._n_actions)
        return epsilon_greedy(greedy_actions(q_values, order), explore, random_actions)

    def _step_epsilon_greedy(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: table indices of one state per env, ``(n_envs,)``
        :return: epsilon-greedy actions (table indices), greedy ties broken at random, with this step's planned
            draws: call it once per step
        """
        explore, random_actions, order = self._step_exploration
        return epsilon_greedy(greedy_actions(self._q[states], order), explore, random_actions)

    def _behaviour_actions(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: table indices of the current states of the envs
        :return: the actions to take now (table indices): epsilon-greedy in the table updated by the previous step
        """
        return self._step_epsilon_greedy(states)

    @abstractmethod
    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        """
        :param next_states: table indices of ``s'``, see :meth:`train`
        :return: the method's ``B(s')``, ``(n_envs,)``, from the table before this step's update
        """

    def train(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_states: np.ndarray,
        terminated: np.ndarray | None,
    ) -> np.ndarray:
        """
        One TD update from the ``n_envs`` transitions of a step (table indices). Envs that visited the same
        ``(s, a)`` move it once, by ``alpha`` times the mean of their TD errors (docs/algorithms/tabular.md).

        :param states: ``s``, ``(n_envs,)``
        :param actions: ``a``
        :param rewards: ``r``
        :param next_states: ``s'``: the state after the step, the final one where a time limit cut the episode;
            where the episode terminated, ``B(s')`` is not used and this is the reset state
        :param terminated: the episode terminated (False where a time limit truncated it); None: no episode ended
        :return: the TD errors, ``(n_envs,)`` (the sum of their squares is added up for the logs)
        """
        # Q(s, a) = q_flat[pairs]: one flat index to read, count and scatter, cheaper than q[s, a] (docs/benchmarks.md,
        # "The per-step tricks, one by one")
        q_flat, pairs = self._q_flat, states * self._n_actions + actions
        # 1 - terminated (None: no episode ended at this step)
        not_terminal = 1.0 if terminated is None else 1.0 - terminated
        # 1-step TD error r + gamma * (1 - terminated) * B(s') - Q(s, a), all from the table before the step
        td_errors = rewards + self.gamma * not_terminal * self._bootstrap_values(next_states) - q_flat[pairs]
        # for the logs; NaN / inf where a reward or a Q-table entry read is: checked before the update changes the table
        self._td_error_sum += (squared := td_errors @ td_errors)
        if finite.ENABLED and not math.isfinite(squared):
            finite.check_td_update(squared, self._q, states, actions, rewards, next_states, td_errors, self.num_timesteps)
        # Q(s, a) += alpha * TD error, shared by the k envs at the same (s, a): each adds 1/k of its step
        np.add.at(q_flat, pairs, self._alpha * (td_errors / np.bincount(pairs)[pairs]))
        return td_errors

    def _step(self, env: VecEnv, callback: BaseCallback, log_interval: int | None) -> bool:
        """
        One step of every env, then the TD update of its ``n_envs`` transitions.

        :return: False if a callback stopped training
        """
        planned = next(self._plan, None)
        if planned is None:
            # the schedules and epsilon-greedy draws of the next PLAN_STEPS steps, in a few array operations (faster
            # than drawing at every step: docs/benchmarks.md, "Tabular methods")
            self._plan = plan_steps(self, PLAN_STEPS)
            planned = next(self._plan)
        self._current_progress_remaining, self.exploration_rate, self._alpha, self._step_exploration = planned
        # table indices; no subtraction where the space starts at 0 (docs/benchmarks.md, "The per-step tricks, one by one")
        obs_start, last_obs = self._observation_start, self._last_obs
        assert isinstance(last_obs, np.ndarray)
        states = last_obs - obs_start if obs_start else last_obs
        actions = self._behaviour_actions(states)
        # the actions as the env takes them (no addition where the space starts at 0, as above)
        env_actions = actions + self._action_start if self._action_start else actions
        new_obs, rewards, dones, infos = env.step(env_actions)
        assert isinstance(new_obs, np.ndarray)
        self.num_timesteps += env.num_envs

        next_obs, terminated = new_obs, None
        ended = dones.nonzero()[0].tolist()
        if ended:
            terminated = dones
            truncated = [idx for idx in ended if is_truncated(infos[idx])]
            if truncated:
                # truncation is not termination: bootstrap from the final state, not the reset one (SB3 #284)
                next_obs, terminated = new_obs.copy(), dones.copy()
                next_obs[truncated] = [final_observation(infos[idx]) for idx in truncated]
                terminated[truncated] = False
            # (the Monitor's episode info and is_success only come with the last step of an episode)
            self._update_info_buffer([infos[idx] for idx in ended], [True] * len(ended))  # type: ignore[arg-type]
        next_states = next_obs - obs_start if obs_start else next_obs
        td_errors = self.train(states, actions, rewards, next_states, terminated)
        self._n_updates += 1
        self._last_obs = new_obs  # type: ignore[assignment]
        self._last_episode_starts = dones

        callback.update_locals(locals())
        if not callback.on_step():
            return False
        # an EvalCallback's predict() switched the policy to eval mode
        if not self.policy.training:
            self.policy.set_training_mode(True)
        self._count_episodes(len(ended), log_interval)
        return True

    def _count_episodes(self, n_done: int, log_interval: int | None) -> None:
        # dump the logs every log_interval episodes, as SB3's off-policy algorithms
        for _ in range(n_done):
            self._episode_num += 1
            if log_interval is not None and self._episode_num % log_interval == 0:
                self.dump_logs()

    def dump_logs(self) -> None:
        """Write the log: ``train/`` and ``rollout/exploration_rate`` here, then SB3's ``time/`` and ``rollout/`` keys."""
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("train/learning_rate", self._alpha)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        n_td_errors = (self._n_updates - self._n_updates_at_dump) * self.n_envs
        if n_td_errors > 0:
            # root-mean-square TD error of the transitions since the last dump
            self.logger.record("train/td_error", float(np.sqrt(self._td_error_sum / n_td_errors)))
            self._td_error_sum, self._n_updates_at_dump = 0.0, self._n_updates
        # SB3's own method (time/episodes, time/fps, rollout/ep_rew_mean, ...), then logger.dump()
        OffPolicyAlgorithm.dump_logs(self)  # type: ignore[arg-type]

    @closes_callbacks_on_error
    def learn(
        self: SelfTabularAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTabularAlgorithm:
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        assert self.env is not None
        # numpy, not torch, on the per-step path: a step is about 20 numpy calls on n_envs numbers (docs/benchmarks.md,
        # "Tabular methods"); this view writes into the policy's parameter
        self._q = self.policy.numpy_table()
        self._q_flat = self._q.reshape(-1)
        # planned for this call's total_timesteps
        self._plan = iter(())
        self.policy.set_training_mode(True)
        callback.on_training_start(locals(), globals())
        callback.on_rollout_start()
        while self.num_timesteps < total_timesteps:
            if not self._step(self.env, callback, log_interval):
                break
        callback.on_rollout_end()
        callback.on_training_end()
        return self
