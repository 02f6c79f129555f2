"""The bias of a model's value estimate against the discounted return its greedy policy obtains."""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_course.callbacks.evaluation import EvaluationCallback
from sb3_course.common.checks import require_bool, require_float
from sb3_course.common.episodes import EpisodeBuffer
from sb3_course.common.obs import add_batch_dim
from sb3_course.common.returns import discount_cumsum
from sb3_course.common.value_estimates import ValueEstimate, value_estimate

__all__ = ["QValueBiasCallback"]


class QValueBiasCallback(EvaluationCallback):
    """
    Every ``eval_freq`` calls, run ``n_eval_episodes`` episodes on the eval env and compare, at every visited step,
    the model's estimate ``Q(s_t, a_t)`` with the discounted return actually obtained from there,
    ``G_t = sum_{k >= t} gamma^(k - t) r_k``: the over- (positive) or under-estimation (negative) of the values.

    Logs ``eval/q_bias_mean`` (mean of ``Q(s_t, a_t) - G_t`` over all the steps of the episodes), ``eval/q_bias_std``
    and ``eval/q_mean``; the last values are kept as ``last_q_bias_mean``, ``last_q_bias_std`` and ``last_q_mean``, the
    per-step arrays as ``last_q_values`` and ``last_returns``.

    The model is asked for its estimate (:func:`sb3_course.common.value_estimates.value_estimate`): ``Q(s, a)`` of
    DQN, QR-DQN, SAC / TD3 / DDPG, FQI, the tabular models, or ``V(s_t)`` in place of ``Q(s_t, a_t)`` for A2C, PPO
    and REINFORCE with ``baseline="value"``; any other model raises a ``ValueError`` when training starts. The return
    is cut at the episode's end, so time-limit truncations bias the last steps upwards unless
    ``bootstrap_truncated=True``; it is in the training env's reward, normalized as the values were fitted. See
    docs/algorithms/callbacks.md for the estimates, the truncation artefact and the rewards.

    :param eval_freq: evaluate every ``eval_freq`` calls (env steps of the vec env, as SB3's ``EvalCallback``)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env; None: built like the training env when training starts
        (:func:`sb3_course.common.eval_env.make_eval_env_like`); its ``VecNormalize`` statistics are synced from
        training before each evaluation
    :param deterministic: act greedily during the evaluation
    :param verbose: 0 no output, 1 one line per evaluation
    :param gamma: discount of the returns; None: the model's ``gamma``
    :param bootstrap_truncated: complete the return of an episode truncated by a time limit with the model's
        estimate at its final observation (default: cut it there)
    :param eval_max_episode_steps: the most steps of an evaluation episode where the eval env has no time limit of
        its own, a truncation too (see :class:`~sb3_course.callbacks.evaluation.EvaluationCallback`); None: 10_000, or
        the launcher's ``--eval-max-episode-steps``
    """

    last_q_values: np.ndarray
    last_returns: np.ndarray

    def __init__(
        self,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 5,
        eval_env: gym.Env | VecEnv | None = None,
        deterministic: bool = True,
        verbose: int = 0,
        gamma: float | None = None,
        bootstrap_truncated: bool = False,
        eval_max_episode_steps: int | None = None,
    ):
        super().__init__(eval_freq, n_eval_episodes, eval_env, deterministic, verbose, eval_max_episode_steps)
        self.gamma = gamma
        self.bootstrap_truncated = bootstrap_truncated
        require_float(self, "gamma", 0.0, 1.0, allow_none=True)
        require_bool(self, "bootstrap_truncated")
        self.last_q_bias_mean: float | None = None
        self.last_q_bias_std: float | None = None
        self.last_q_mean: float | None = None
        self.n_evaluations = 0
        # the model's estimate, Q(s, a) or V(s), found when training starts
        self.value_estimate: ValueEstimate | None = None
        self._gamma = 0.0

    def _init_callback(self) -> None:
        estimate = value_estimate(self.model, "QValueBiasCallback")
        model_gamma = getattr(self.model, "gamma", None)
        if self.gamma is None and model_gamma is None:
            raise ValueError(f"{type(self.model).__name__} has no gamma: give QValueBiasCallback(gamma=...)")
        self.value_estimate = estimate
        self._gamma = float(self.gamma if self.gamma is not None else model_gamma)  # type: ignore[arg-type]
        self._setup_eval_env()

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            self.evaluate()
            self.logger.record("eval/q_bias_mean", self.last_q_bias_mean)
            self.logger.record("eval/q_bias_std", self.last_q_bias_std)
            self.logger.record("eval/q_mean", self.last_q_mean)
            if self.verbose >= 1:
                print(
                    f"Eval num_timesteps={self.num_timesteps}, Q bias={self.last_q_bias_mean:.2f} "
                    f"+/- {self.last_q_bias_std:.2f}, Q mean={self.last_q_mean:.2f}"
                )
            self._dump()
        return True

    def evaluate(self) -> float:
        """
        Run the episodes of one evaluation now and update the ``last_*`` attributes (the logging is ``_on_step``'s).

        :return: the mean bias ``Q(s_t, a_t) - G_t`` over the steps of the episodes
        """
        episodes = self._run_episodes(self._sync_eval_env())
        q_values = np.concatenate([q for q, _, _ in episodes])
        returns = np.concatenate([self._returns(rewards, tail) for _, rewards, tail in episodes])
        bias = q_values - returns
        self.last_q_values, self.last_returns = q_values, returns
        self.last_q_bias_mean, self.last_q_bias_std = float(bias.mean()), float(bias.std())
        self.last_q_mean = float(q_values.mean())
        self.n_evaluations += 1
        return self.last_q_bias_mean

    def _returns(self, rewards: np.ndarray, tail: float) -> np.ndarray:
        """``G_t = sum_{k >= t} gamma^(k - t) r_k + gamma^(T - t) tail`` for each step ``t`` of an episode of ``T`` steps."""
        return discount_cumsum(rewards, self._gamma) + tail * self._gamma ** np.arange(len(rewards), 0, -1)

    def _estimate(self, observations: Any, actions: np.ndarray) -> np.ndarray:
        assert self.value_estimate is not None, "the callback is initialised when training starts"
        return self.value_estimate.estimate(observations, actions)

    def _tail(self, final_observation: Any) -> float:
        """The model's estimate at the final observation of a truncated episode, with its greedy action."""
        batch = add_batch_dim(final_observation)
        action, _ = self.model.predict(batch, deterministic=True)
        return float(self._estimate(batch, action)[0])

    def _run_episodes(self, env: VecEnv) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """
        :return: the estimates and the rewards (those the values were fitted on) of each step of each finished
            episode, and the estimate that completes its return (0 unless ``bootstrap_truncated`` and truncated)
        """
        n_envs = env.num_envs
        # as SB3's evaluate_policy: the episodes are spread evenly over the envs
        targets = np.array([(self.n_eval_episodes + i) // n_envs for i in range(n_envs)])
        counts = np.zeros(n_envs, dtype=np.int64)
        # the estimates and rewards as float64 (the returns are summed in float64)
        buffer = EpisodeBuffer(n_envs, env.observation_space, reward_dtype=np.float64)
        episodes: list[tuple[np.ndarray, np.ndarray, float]] = []
        eval_normalize, training_normalize = unwrap_vec_normalize(env), self.model.get_vec_normalize_env()
        observations = env.reset()
        states, episode_starts = None, np.ones(n_envs, dtype=bool)
        while (counts < targets).any():
            actions, states = self.model.predict(observations, states, episode_starts, self.deterministic)  # type: ignore[arg-type]
            estimates = self._estimate(observations, actions)
            observations, rewards, dones, infos = env.step(actions)
            if eval_normalize is not None:
                rewards = eval_normalize.get_original_reward()
            if training_normalize is not None:
                # the values were fitted on the training env's normalized rewards (a no-op without norm_reward)
                rewards = training_normalize.normalize_reward(rewards)
            # no observation is kept: only the estimates and rewards of the steps
            buffer.add(None, actions, rewards, dones, infos, estimates=estimates)
            for episode in buffer.pop_finished():
                if counts[episode.env_index] < targets[episode.env_index]:
                    # (episodes beyond an env's target are dropped, as evaluate_policy does)
                    tail = self._tail(episode.final_observation) if self.bootstrap_truncated and episode.truncated else 0.0
                    episodes.append((episode.extras["estimates"].astype(np.float64), episode.rewards, tail))
                    counts[episode.env_index] += 1
            episode_starts = dones
        return episodes
