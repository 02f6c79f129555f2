"""REINFORCE, Monte-Carlo policy gradient (Williams, 1992): https://link.springer.com/article/10.1007/BF00992696"""

import warnings
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule, obs_as_tensor, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv

from sb3_course.common import finite
from sb3_course.common.checks import check_base_arguments, require_bool, require_choice, require_float, require_int, require_lr
from sb3_course.common.episodes import Episode, EpisodeBuffer
from sb3_course.common.interrupt import closes_callbacks_on_error
from sb3_course.common.obs import Observation, join, take
from sb3_course.common.random_state import SavesRandomState
from sb3_course.common.spaces import check_spaces
from sb3_course.reinforce.batch import EpisodeBatch, critic_values, episode_returns, gradient_variance
from sb3_course.reinforce.checks import check_targets, check_unfinished
from sb3_course.reinforce.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, REINFORCEPolicy

SelfREINFORCE = TypeVar("SelfREINFORCE", bound="REINFORCE")

BASELINES = ("none", "mean", "value")
SUPPORTED_ACTION_SPACES = (spaces.Discrete, spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)
SUPPORTED_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict)


class REINFORCE(SavesRandomState, OnPolicyAlgorithm):
    """
    REINFORCE (Williams, 1992): vanilla Monte-Carlo policy gradient from complete episodes. Each update uses at least
    ``n_episodes`` finished episodes and ascends ``1/N sum_i sum_t grad log pi(a_t|s_t) (Psi_t - b(s_t))``, with
    ``Psi_t`` the reward-to-go or the whole return and ``b`` none, a moving average or a learned ``V_phi``.
    Episodes still running at an update carry over to the next one; a truncated episode is bootstrapped with
    ``V_phi(s_T)`` when there is a critic. See docs/algorithms/reinforce.md.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of the policy, it can be a function of the progress remaining (from 1 to 0)
    :param n_episodes: Minimum number of finished episodes (over all envs) per update
    :param gamma: Discount factor
    :param reward_to_go: Use the reward-to-go ``G_t`` instead of the whole-trajectory return ``R(tau)``
    :param baseline: ``"none"``, ``"mean"`` (moving average of returns) or ``"value"`` (learned ``V_phi(s)``)
    :param baseline_decay: Decay of the moving average for ``baseline="mean"``, in [0, 1)
    :param vf_learning_rate: Learning rate of the critic for ``baseline="value"`` (float or schedule);
        ``None`` uses ``learning_rate``
    :param n_value_epochs: Number of epochs of regression of ``V_phi`` on the returns at each update
    :param value_batch_size: Minibatch size of that regression (``None``: the whole batch at once)
    :param normalize_advantage: Normalize the advantages over the batch (zero mean, unit std)
    :param ent_coef: Entropy coefficient of the loss
    :param max_grad_norm: Maximum norm of the policy gradient (clipping); ``None``: no clipping
    :param log_grad_var: Log ``train/grad_var``, the variance of the gradient estimator over the batch's episodes.
        Off by default: its batched backward pass (one per episode of the batch) took a quarter of the run's time on
        CartPole-v1 (docs/benchmarks.md, "REINFORCE's costs"); it changes nothing else
    :param max_unfinished_steps: Most steps an episode may run in one env without ending: REINFORCE learns from
        finished episodes only, so an env that never ends one stops training with a ValueError (give it a time limit)
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: REINFORCEPolicy  # type: ignore[assignment]
    rollout_buffer: EpisodeBuffer  # type: ignore[assignment]
    vf_lr_schedule: Schedule

    def __init__(
        self,
        policy: str | type[REINFORCEPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        n_episodes: int = 8,
        gamma: float = 0.99,
        reward_to_go: bool = True,
        baseline: str = "value",
        baseline_decay: float = 0.9,
        vf_learning_rate: float | Schedule | None = None,
        n_value_epochs: int = 5,
        value_batch_size: int | None = None,
        normalize_advantage: bool = False,
        ent_coef: float = 0.0,
        max_grad_norm: float | None = None,
        log_grad_var: bool = False,
        max_unfinished_steps: int = 100_000,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_base_arguments(verbose, stats_window_size, policy_kwargs, seed, tensorboard_log)
        super().__init__(
            policy,  # type: ignore[arg-type]
            env,
            learning_rate=learning_rate,
            n_steps=1,  # not used: rollouts last until n_episodes episodes are complete
            gamma=gamma,
            gae_lambda=1.0,  # not used: Monte-Carlo returns
            ent_coef=ent_coef,
            vf_coef=0.0,  # not used: the critic has its own optimizer
            max_grad_norm=max_grad_norm,  # type: ignore[arg-type]
            use_sde=False,  # not supported by REINFORCE
            sde_sample_freq=-1,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.n_episodes = n_episodes
        self.reward_to_go = reward_to_go
        self.baseline = baseline
        self.baseline_decay = baseline_decay
        self.vf_learning_rate = vf_learning_rate
        self.n_value_epochs = n_value_epochs
        self.value_batch_size = value_batch_size
        self.normalize_advantage = normalize_advantage
        self.log_grad_var = log_grad_var
        self.max_unfinished_steps = max_unfinished_steps
        # moving-average baseline b (``baseline="mean"``), saved with the model
        self.mean_baseline: float | None = None
        self._check_hyperparameters()
        if _init_setup_model:
            self._setup_model()

    def _check_hyperparameters(self) -> None:
        require_int(self, "n_episodes", 1)
        require_int(self, "max_unfinished_steps", 1)
        require_float(self, "gamma", 0.0, 1.0)
        require_bool(self, "reward_to_go")
        require_choice(self, "baseline", BASELINES)
        require_float(self, "baseline_decay", 0.0, 1.0, high_open=True)
        require_int(self, "n_value_epochs", 1)
        require_int(self, "value_batch_size", 1, allow_none=True)
        require_bool(self, "normalize_advantage")
        require_bool(self, "log_grad_var")
        require_float(self, "ent_coef")
        require_float(self, "max_grad_norm", 0.0, low_open=True, allow_none=True, allow_inf=True)
        require_lr(self, "learning_rate")
        require_lr(self, "vf_learning_rate", allow_none=True)

    def _setup_model(self) -> None:
        check_spaces(self, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)
        self._setup_lr_schedule()
        vf_learning_rate = self.learning_rate if self.vf_learning_rate is None else self.vf_learning_rate
        self.vf_lr_schedule = FloatSchedule(vf_learning_rate)
        self.set_random_seed(self.seed)
        self.rollout_buffer = EpisodeBuffer(self.n_envs, self.observation_space)
        value_baseline = self.baseline == "value"
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            value_baseline=value_baseline,
            vf_lr_schedule=self.vf_lr_schedule,
            **self.policy_kwargs,
        )
        self.policy = self.policy.to(self.device)
        self._maybe_recommend_cpu("REINFORCEPolicy")

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        env_will_reset = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_will_reset:
            finite.check_observation(self._last_obs, "reset observation", f"num_timesteps={self.num_timesteps}")  # type: ignore[arg-type]
            n_discarded = self.rollout_buffer.reset()
            if n_discarded > 0 and self.verbose >= 1:
                warnings.warn(f"The env was reset: {n_discarded} steps of unfinished episodes were discarded")
        return result

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,  # type: ignore[override]
        n_rollout_steps: int,
    ) -> bool:
        """
        Run the current policy in every env until ``n_episodes`` episodes are finished, into ``rollout_buffer`` (the
        :class:`EpisodeBuffer`; ``n_rollout_steps`` is not used).

        :return: True if the rollout completed, False if a callback stopped it
        """
        assert self._last_obs is not None, "No previous observation was provided"
        episode_buffer: EpisodeBuffer = rollout_buffer  # type: ignore[assignment]
        self.policy.set_training_mode(False)
        callback.on_rollout_start()
        # (built after on_rollout_start: a hook a callback adds there counts)
        sample = self.policy.rollout_sampler()
        # the Gaussian's samples are stored as drawn; the env gets them clipped to its bounds
        bounds = (self.action_space.low, self.action_space.high) if isinstance(self.action_space, spaces.Box) else None
        while episode_buffer.n_finished < self.n_episodes:
            with th.no_grad():
                actions = sample(obs_as_tensor(self._last_obs, self.device)).cpu().numpy()  # type: ignore[arg-type]
            clipped_actions = actions if bounds is None else np.clip(actions, *bounds)
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += env.num_envs
            # the first NaN / inf stops training before anything uses it
            finite.check_step(new_obs, rewards, dones, infos, self.num_timesteps)
            self._update_info_buffer(infos, dones)
            episode_buffer.add(self._last_obs, actions, rewards, dones, infos)  # type: ignore[arg-type]
            if episode_buffer.n_stored_steps >= self.max_unfinished_steps:
                check_unfinished(episode_buffer, self.max_unfinished_steps)

            callback.update_locals(locals())
            continue_training = callback.on_step()
            # stored and advanced even when a callback stops training: a later learn() continues without a gap
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones
            if not continue_training:
                return False

        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def train(self) -> None:
        """Update the policy (and the critic) from the finished episodes of the last rollout."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        episodes = self.rollout_buffer.pop_finished()
        batch = self.make_batch(episodes)

        log_prob, entropy = self.policy.evaluate_actions(batch.observations, batch.actions)
        # the textbook line: gradient ascent on log pi * advantage (advantages carry no gradient)
        policy_loss = -(log_prob * batch.advantages).mean()
        assert entropy is not None  # every SB3 distribution of the supported spaces has one
        entropy_mean = entropy.mean()
        loss = policy_loss - self.ent_coef * entropy_mean
        finite.check_value(loss.item(), "loss", f"num_timesteps={self.num_timesteps}")  # before the step changes anything

        # (before loss.backward() frees the graph)
        grad_var = (
            gradient_variance(log_prob, batch.advantages, batch.episode_index, len(episodes), self.policy.actor_parameters())
            if self.log_grad_var
            else None
        )
        self.policy.optimizer.zero_grad()
        loss.backward()
        max_norm = float("inf") if self.max_grad_norm is None else self.max_grad_norm
        grad_norm = th.nn.utils.clip_grad_norm_(self.policy.actor_parameters(), max_norm)
        self.policy.optimizer.step()

        if self.baseline == "value":
            value_loss = self._fit_value(batch.observations, batch.value_targets)
            finite.check_value(value_loss, "value loss", f"num_timesteps={self.num_timesteps}")
            self.logger.record("train/value_loss", value_loss)
        self._n_updates += 1

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/n_episodes", len(episodes))
        self.logger.record("train/n_steps", len(batch.actions))
        self.logger.record("train/policy_loss", policy_loss.item())
        self.logger.record("train/entropy", entropy_mean.item())
        self.logger.record("train/baseline", batch.baselines.mean().item())
        self.logger.record("train/grad_norm", grad_norm.item())
        if grad_var is not None:
            self.logger.record("train/grad_var", grad_var)

    def make_batch(self, episodes: list[Episode]) -> EpisodeBatch:
        """
        Flatten finished episodes and compute the returns, baselines and advantages used in the loss.

        :param episodes: finished episodes, at least one
        :return: the batch, as tensors on the model's device
        """
        observations = join([episode.observations for episode in episodes])
        obs_tensor = obs_as_tensor(observations, self.device)  # type: ignore[arg-type]
        actions = th.as_tensor(np.concatenate([episode.actions for episode in episodes]), device=self.device)
        if isinstance(self.action_space, spaces.Box):
            # the Gaussian is over the flattened action (multi-dimensional Box spaces), as in SB3's RolloutBuffer
            actions = actions.reshape(len(actions), -1)
        lengths = np.array([len(episode) for episode in episodes])
        episode_index = th.as_tensor(np.repeat(np.arange(len(episodes)), lengths), device=self.device)

        values, last_values = (
            critic_values(self.policy, obs_tensor, episodes) if self.baseline == "value" else (None, np.zeros(len(episodes)))
        )
        returns = episode_returns(episodes, self.gamma, self.reward_to_go, last_values)
        # the critic always learns the value of s_t: the reward-to-go from t
        value_targets = returns if self.reward_to_go else episode_returns(episodes, self.gamma, True, last_values)
        baselines = self._baselines(returns, values, lengths)
        advantages = returns - baselines
        check_targets(advantages, value_targets, episodes, lengths, self.num_timesteps)
        if self.normalize_advantage and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

        returns_t, value_targets_t, baselines_t, advantages_t = (
            th.as_tensor(array, dtype=th.float32, device=self.device)
            for array in (returns, value_targets, baselines, advantages)
        )
        return EpisodeBatch(obs_tensor, actions, episode_index, returns_t, value_targets_t, baselines_t, advantages_t)

    def _baselines(self, returns: np.ndarray, values: np.ndarray | None, lengths: np.ndarray) -> np.ndarray:
        """
        :param returns: ``Psi_t`` of every step
        :param values: ``V_phi(s_t)`` of every step (``baseline="value"``)
        :param lengths: length of every episode
        :return: ``b`` of every step; updates the moving average for ``baseline="mean"``
        """
        if self.baseline == "value":
            assert values is not None
            if self.reward_to_go:
                return values
            # R(tau) includes the rewards before t: its baseline is the expected whole return V(s_0), per episode
            first_steps = np.cumsum(lengths) - lengths
            return np.repeat(values[first_steps], lengths)
        if self.baseline == "none":
            return np.zeros_like(returns)
        batch_mean = float(returns.mean())
        # b comes from earlier batches only; the first batch initialises it
        baseline = batch_mean if self.mean_baseline is None else self.mean_baseline
        self.mean_baseline = self.baseline_decay * baseline + (1.0 - self.baseline_decay) * batch_mean
        return np.full_like(returns, baseline)

    def _fit_value(self, observations: PyTorchObs, value_targets: th.Tensor) -> float:
        """
        Regress ``V_phi(s_t)`` on the Monte-Carlo returns (MSE) for ``n_value_epochs`` epochs.

        :return: the mean loss of the last epoch
        """
        update_learning_rate(self.policy.value_optimizer, self.vf_lr_schedule(self._current_progress_remaining))
        n_samples = len(value_targets)
        batch_size = n_samples if self.value_batch_size is None else self.value_batch_size
        losses: list[float] = []
        for _ in range(self.n_value_epochs):
            losses = []
            for indices in th.randperm(n_samples, device=self.device).split(batch_size):
                obs = observations if batch_size >= n_samples else take(observations, indices)
                target = value_targets if batch_size >= n_samples else value_targets[indices]
                value_loss = th.nn.functional.mse_loss(self.policy.predict_values(obs), target)
                self.policy.value_optimizer.zero_grad()
                value_loss.backward()
                self.policy.value_optimizer.step()
                losses.append(value_loss.item())
        return float(np.mean(losses))

    @closes_callbacks_on_error
    def learn(
        self: SelfREINFORCE,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "REINFORCE",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfREINFORCE:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @property
    def state_value(self) -> Callable[[Observation], np.ndarray] | None:
        """The value-estimate protocol: ``V_phi(s)`` of a batch of observations; None without ``baseline="value"``."""
        if self.baseline != "value":
            return None

        @th.no_grad()
        def values(observations: Observation) -> np.ndarray:
            return self.policy.predict_values(self.policy.obs_to_tensor(observations)[0]).flatten().cpu().numpy()

        return values

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        if self.baseline == "value":
            state_dicts.append("policy.value_optimizer")
        return state_dicts, []

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "vf_lr_schedule"]
