"""
The loop shared by the tabular temporal-difference control methods (Q-learning, SARSA, Expected SARSA):
epsilon-greedy acting in every env of a ``VecEnv`` and one vectorised TD update of the ``n_envs`` transitions per
step. Sutton & Barto, *Reinforcement Learning: An Introduction* (2nd ed.), chapter 6.
"""

from abc import abstractmethod
from collections.abc import Iterator
from functools import partial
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

from sb3_course.common.checks import require as require_hyperparameter
from sb3_course.common.spaces import check_spaces
from sb3_course.tabular.policies import TabularPolicy

SelfTabularAlgorithm = TypeVar("SelfTabularAlgorithm", bound="TabularAlgorithm")

SUPPORTED_SPACES = (spaces.Discrete,)


# steps planned at once by plan_steps
PLAN_STEPS = 256


# (progress remaining, epsilon, alpha, this step's exploration: (coins, random actions) or None when no env explores)
PlannedStep = tuple[float, float, float, tuple[np.ndarray, np.ndarray] | None]


def plan_steps(model: "TabularAlgorithm", n_steps: int) -> Iterator[PlannedStep]:
    """
    The schedules and the exploration draws of the next ``n_steps`` steps, computed in a few array operations:
    a tabular method's per-step cost is numpy's per-call overhead on arrays of ``n_envs`` numbers, so the coins and
    random actions of epsilon-greedy are drawn for many steps at once instead of by ~10 small calls per step.

    Step ``k`` of the plan is the one that starts at ``num_timesteps + k * n_envs``: its progress remaining, epsilon
    and alpha are exactly those SB3's per-step ``_update_current_progress_remaining`` and the schedules give.

    :param model: the algorithm, at the start of the first planned step
    :param n_steps: number of steps to plan
    :return: an iterator over the planned steps
    """
    n_envs, n_actions = model.n_envs, model._n_actions
    starts = model.num_timesteps + n_envs * np.arange(n_steps)
    progress_remaining: list[float] = (1.0 - starts / model._total_timesteps).tolist()
    epsilons = [float(model.exploration_schedule(p)) for p in progress_remaining]
    alphas = [float(model.lr_schedule(p)) for p in progress_remaining]
    # one draw for the coin and one for the random action of every env at every step
    uniform = np.random.random((n_steps, 2, n_envs))
    explore = uniform[:, 0] < np.array(epsilons)[:, None]
    # (rounding could reach n_actions when u is just below 1)
    random_actions = np.minimum((uniform[:, 1] * n_actions).astype(np.int64), n_actions - 1)
    any_explore = [bool(any_k) for any_k in np.any(explore, axis=1).tolist()]
    exploration = [(explore[k], random_actions[k]) if any_k else None for k, any_k in enumerate(any_explore)]
    return iter(list(zip(progress_remaining, epsilons, alphas, exploration, strict=True)))


class TabularAlgorithm(BaseAlgorithm):
    """
    Base of the tabular TD control methods. At every step, in each of the ``n_envs`` envs, it takes the
    epsilon-greedy action ``a`` in ``s``, observes ``r, s'`` and moves the table towards the method's target:

    ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * (1 - terminated) * B(s') - Q(s, a))``

    where the bootstrap value ``B(s')`` is what distinguishes the methods (``max_a' Q(s', a')`` for Q-learning,
    ``Q(s', a')`` of the next action for SARSA, its expectation for Expected SARSA).

    **Why ``BaseAlgorithm`` with its own ``learn()``** (as sb3-contrib's ARS): ``OffPolicyAlgorithm`` would bring a
    replay buffer, ``train_freq`` / ``gradient_steps`` and an optimizer, none of which a tabular method has (an
    update per transition, in closed form); ``OnPolicyAlgorithm`` collects ``n_steps`` before updating. The loop
    here fires the callbacks at their usual places, keeps SB3's counters (``num_timesteps``, ``_episode_num``,
    ``_n_updates``, ``_last_obs``) and logs through SB3's own ``dump_logs`` (``time/``, ``rollout/`` keys).

    **Vectorised update**: the ``n_envs`` TD errors of a step are computed from the table as it was before the
    step (like a minibatch), then applied in one scatter (``np.add.at``). Envs that visited the same ``(s, a)``
    pair in the same step move it once, by ``alpha`` times the *mean* of their TD errors: the pair gets the mean
    target (summing the errors instead would move it by ``k * alpha`` for ``k`` duplicates, and overshoot
    when ``k * alpha > 1``). With one env this is the textbook update.

    **Truncation is not termination**: ``B(s')`` is dropped only when the episode terminated; when a time limit cut
    it off, the final observation (``infos[i]["terminal_observation"]``, not the reset one) is bootstrapped
    (SB3 #284, the ``timeouts`` of the replay buffer).

    The per-step path uses only numpy (the Q-table is a numpy view of the policy's parameter): no torch call; the
    schedules and the epsilon-greedy draws are planned ``PLAN_STEPS`` steps at a time (:func:`plan_steps`).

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
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device="cpu",  # the table is a CPU tensor shared with a numpy view (see the class docstring)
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
        require = partial(require_hyperparameter, self)
        require(0.0 <= self.gamma <= 1.0, "gamma", "a float in [0, 1]")
        require(0.0 <= self.exploration_fraction <= 1.0, "exploration_fraction", "a float in [0, 1]")
        for name in ("exploration_initial_eps", "exploration_final_eps"):
            require(0.0 <= getattr(self, name) <= 1.0, name, "a probability in [0, 1]")
        require(callable(self.learning_rate) or self.learning_rate > 0, "learning_rate", "a float > 0 or a schedule")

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
        self._step_exploration: tuple[np.ndarray, np.ndarray] | None = None

    def _excluded_save_params(self) -> list[str]:
        # _q and _q_flat are views of the policy's parameter (saved in policy.pth), re-attached at each learn();
        # the plan belongs to one learn() call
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

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The greedy action ``argmax_a Q(s, a)``; with ``deterministic=False`` a random action instead, for each
        observation, with probability ``exploration_rate`` (epsilon-greedy, as SB3's DQN).

        :param observation: the input observation (single or batched)
        :param state: not used (no recurrent state)
        :param episode_start: not used
        :param deterministic: greedy actions only
        :return: the actions and the (unused) state
        """
        actions, state = self.policy.predict(observation, state, episode_start, deterministic)
        if deterministic or self.exploration_rate == 0.0:
            return actions, state
        explore = np.random.random(actions.shape) < self.exploration_rate
        random_actions = np.random.randint(self._n_actions, size=actions.shape) + self._action_start
        return np.where(explore, random_actions, actions).astype(actions.dtype), state

    def _epsilon_greedy(self, states: np.ndarray) -> np.ndarray:
        """
        Epsilon-greedy actions with fresh draws (for any batch of states; the per-step path uses
        :meth:`_step_epsilon_greedy`).

        :param states: table indices of the states, ``(batch,)``
        :return: epsilon-greedy actions (table indices), ``(batch,)``
        """
        actions = self._q[states].argmax(axis=1)
        uniform = np.random.random((2, len(states)))
        explore = uniform[0] < self.exploration_rate
        random_actions = np.minimum((uniform[1] * self._n_actions).astype(np.int64), self._n_actions - 1)
        return np.where(explore, random_actions, actions)

    def _step_epsilon_greedy(self, states: np.ndarray) -> np.ndarray:
        """
        Epsilon-greedy actions for the ``n_envs`` envs with this step's planned draws (see :func:`plan_steps`);
        call it once per step.

        :param states: table indices of one state per env, ``(n_envs,)``
        :return: epsilon-greedy actions (table indices), ``(n_envs,)``
        """
        actions = self._q[states].argmax(axis=1)
        if self._step_exploration is None:
            return actions
        explore, random_actions = self._step_exploration
        return np.where(explore, random_actions, actions)

    @abstractmethod
    def _behaviour_actions(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: table indices of the current states of the envs
        :return: the actions to take now (table indices)
        """

    @abstractmethod
    def _bootstrap_values(self, next_states: np.ndarray) -> np.ndarray:
        """
        :param next_states: table indices of ``s'``, see :meth:`train`
        :return: the method's ``B(s')``, ``(n_envs,)``, from the table before this step's update: a new float64
            array (``train`` turns it into the TD errors in place)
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
        One TD update from the ``n_envs`` transitions of a step (table indices):
        ``Q(s, a) += alpha * mean over the envs at (s, a) of [r + gamma (1 - terminated) B(s') - Q(s, a)]``.

        :param states: ``s``, ``(n_envs,)``
        :param actions: ``a``
        :param rewards: ``r``
        :param next_states: ``s'``: the state after the step, the final one where a time limit cut the episode;
            where the episode terminated, ``B(s')`` is not used and this is the reset state (see :meth:`_step`)
        :param terminated: the episode terminated (False where a time limit truncated it); None: no episode ended
        :return: the TD errors, ``(n_envs,)``
        """
        q_flat = self._q_flat
        flat = states * self._n_actions + actions
        td_errors = self._bootstrap_values(next_states)
        td_errors *= self.gamma
        if terminated is not None:
            # 1-step TD target: nothing is bootstrapped after a true termination (truncated episodes are)
            td_errors[terminated] = 0.0
        # (in place: the bootstrap array becomes r + gamma * B(s') - Q(s, a))
        td_errors += rewards
        td_errors -= q_flat[flat]
        # duplicated (s, a) pairs share the step: each gets alpha * (its TD error) / (number of duplicates)
        steps = td_errors / np.bincount(flat)[flat]
        steps *= self._alpha
        np.add.at(q_flat, flat, steps)
        return td_errors

    @staticmethod
    def _final_observations(
        new_obs: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        :return: ``s'`` of every env (the final observation, not the reset one, where a time limit cut the
            episode) and whether the episode *terminated*
        """
        truncated = [idx for idx in np.flatnonzero(dones).tolist() if infos[idx].get("TimeLimit.truncated", False)]
        next_obs, terminated = new_obs.copy(), dones.copy()
        for idx in truncated:
            # truncation is not termination: bootstrap from the final state (SB3 #284)
            next_obs[idx] = infos[idx]["terminal_observation"]
            terminated[idx] = False
        return next_obs, terminated

    def _step(self, env: VecEnv, callback: BaseCallback, log_interval: int | None) -> bool:
        """
        One step of every env, then the TD update of its ``n_envs`` transitions.

        Where an episode terminated, ``B(s')`` is multiplied by 0, so ``next_states`` keeps the reset state there
        (no copy of the terminal observation on the hot path; SARSA draws the next episode's first action in it).

        :return: False if a callback stopped training
        """
        planned = next(self._plan, None)
        if planned is None:
            self._plan = plan_steps(self, PLAN_STEPS)
            planned = next(self._plan)
        # this step's progress remaining, epsilon, alpha and exploration draws
        self._current_progress_remaining, self.exploration_rate, self._alpha, self._step_exploration = planned
        obs_start = self._observation_start
        last_obs: np.ndarray = self._last_obs  # type: ignore[assignment]
        states = last_obs - obs_start if obs_start else last_obs
        actions = self._behaviour_actions(states)
        new_obs, rewards, dones, infos = env.step(actions + self._action_start if self._action_start else actions)
        assert isinstance(new_obs, np.ndarray)
        self.num_timesteps += env.num_envs

        n_done = int(np.count_nonzero(dones))
        next_obs, terminated = new_obs, None
        if n_done:
            done_infos = [infos[idx] for idx in np.flatnonzero(dones).tolist()]
            terminated = dones
            if any(info.get("TimeLimit.truncated", False) for info in done_infos):
                next_obs, terminated = self._final_observations(new_obs, dones, infos)
            # (the Monitor's episode info and is_success only come with the last step of an episode)
            self._update_info_buffer(done_infos, [True] * n_done)  # type: ignore[arg-type]
        next_states = next_obs - obs_start if obs_start else next_obs
        td_errors = self.train(states, actions, rewards, next_states, terminated)
        self._n_updates += 1
        self._td_error_sum += td_errors @ td_errors
        self._last_obs = new_obs  # type: ignore[assignment]
        self._last_episode_starts = dones

        callback.update_locals(locals())
        if not callback.on_step():
            return False
        # an EvalCallback's predict() switched the policy to eval mode
        if not self.policy.training:
            self.policy.set_training_mode(True)
        if n_done:
            self._count_episodes(n_done, log_interval)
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

    def learn(
        self: SelfTabularAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 100,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTabularAlgorithm:
        """
        Return a trained model.

        :param total_timesteps: The total number of samples (env steps) to train on
        :param callback: callback(s) called at every step with state of the algorithm.
        :param log_interval: The number of episodes before logging (None: never)
        :param tb_log_name: the name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        assert self.env is not None
        # the numpy view of the policy's table that the steps update in place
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
