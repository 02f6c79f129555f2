"""
Callbacks of the course, usable from Python and from a zoo yml ``callback:`` entry with keyword arguments:

* :class:`QValueBiasCallback`: the bias ``Q(s_t, a_t) - G_t`` of the value estimate against the discounted return
  actually obtained by the greedy policy (the over-estimation of Q-learning, measured);
* :class:`DatasetRecorderCallback`: every transition an algorithm collects, written to a local Minari dataset (the
  experience of one algorithm becomes the offline dataset of another, e.g. PPO's for FQI);
* :class:`SolvedCallback`: the first timestep at which the evaluation mean reaches a threshold (the env's
  ``reward_threshold`` by default), optionally stopping training there.

The zoo builds the callbacks of a yml entry before any env exists, so the evaluation callbacks build their eval env
from the training env when training starts (:func:`make_eval_env_like`)::

    CartPole-v1:
      callback:
        - sb3_course.callbacks.QValueBiasCallback: {eval_freq: 10000, n_eval_episodes: 5}
        - sb3_course.callbacks.SolvedCallback: {eval_freq: 10000, stop_training: true}
        - sb3_course.callbacks.DatasetRecorderCallback: {dataset_id: cartpole/dqn-v0}
"""

import numbers
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from sb3_contrib import QRDQN
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.policies import ActorCriticPolicy, ContinuousCritic
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecFrameStack,
    VecNormalize,
    VecTransposeImage,
    unwrap_vec_normalize,
)

from sb3_course.common.checks import require, require_positive_int
from sb3_course.common.eval_env import (
    first_env_spec,
    make_eval_env_like,
    rebuildable_spec,
    sync_normalization,
)
from sb3_course.common.returns import discount_cumsum
from sb3_course.fqi import FQI
from sb3_course.fqi.policies import CEMQPolicy
from sb3_course.reinforce.policies import REINFORCEPolicy
from sb3_course.tabular.td import TabularAlgorithm

__all__ = ["DatasetRecorderCallback", "QValueBiasCallback", "SolvedCallback", "make_eval_env_like"]


# ---- evaluation callbacks -------------------------------------------------------------------------------------------


class _EvaluationCallback(BaseCallback):
    """
    Base of the callbacks that evaluate the model every ``eval_freq`` calls on an eval env, given or built like the
    training env when training starts (:func:`make_eval_env_like`, seeded with the model's seed).

    :param eval_freq: evaluate every ``eval_freq`` calls of the callback (env steps of the vec env, as SB3's
        ``EvalCallback``: ``eval_freq * n_envs`` timesteps)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env (a ``gym.Env`` is wrapped in a ``DummyVecEnv``); None: built like the training env
    :param deterministic: evaluate the deterministic (greedy) actions
    :param verbose: 0 no output, 1 one line per evaluation
    """

    eval_env: VecEnv | None

    def __init__(
        self,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 5,
        eval_env: gym.Env | VecEnv | None = None,
        deterministic: bool = True,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self.deterministic = deterministic
        for name in ("eval_freq", "n_eval_episodes"):
            require_positive_int(self, name)
        if eval_env is not None and not isinstance(eval_env, (gym.Env, VecEnv)):
            raise ValueError(f"Invalid eval_env={eval_env!r}: expected a gym.Env, a VecEnv or None")
        if isinstance(eval_env, gym.Env):
            # as SB3's EvalCallback
            eval_env = DummyVecEnv([lambda: eval_env])  # type: ignore[list-item, return-value]
        self._given_eval_env = eval_env is not None
        self.eval_env = eval_env
        # the training env the eval env was built from (rebuilt when the model's env changes)
        self._built_from: VecEnv | None = None

    def _setup_eval_env(self) -> None:
        training_env = self.training_env
        if training_env is None:
            raise ValueError(f"{type(self).__name__} needs a model with an env")
        if not self._given_eval_env:
            if self._built_from is not training_env:
                if self.eval_env is not None:
                    self.eval_env.close()
                self.eval_env = make_eval_env_like(training_env, seed=self.model.seed)
                self._built_from = training_env
            return
        assert self.eval_env is not None
        if self.eval_env.action_space != training_env.action_space:
            raise ValueError(f"The eval env's action space {self.eval_env.action_space} is not the training env's "
                             f"{training_env.action_space}")  # fmt: skip
        normalize = unwrap_vec_normalize(training_env)
        if normalize is not None and normalize.norm_obs and unwrap_vec_normalize(self.eval_env) is None:
            raise ValueError("The training env normalizes its observations (VecNormalize) but the eval env does not: "
                             "wrap it in VecNormalize(eval_env, training=False, norm_reward=False)")  # fmt: skip

    def _sync_eval_env(self) -> VecEnv:
        """:return: the eval env, with the training env's normalization statistics"""
        assert self.eval_env is not None, "the eval env is built when training starts"
        sync_normalization(self.training_env, self.eval_env)
        return self.eval_env

    def _dump(self) -> None:
        # as SB3's EvalCallback: the evaluation is printed with its timestep
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)


# (observations of a VecEnv, the actions taken in them) -> Q(s, a) or V(s) of each, shape (n_envs,)
Estimator = Callable[[Any, np.ndarray], np.ndarray]


def _taken(q_values: np.ndarray, actions: np.ndarray, start: int = 0) -> np.ndarray:
    """``Q(s_i, a_i)`` from ``Q(s_i, .)``, shape (batch, n_actions), and discrete actions (``start``: the first one)."""
    indices = np.asarray(actions).reshape(-1).astype(np.int64) - start
    return q_values[np.arange(len(indices)), indices]


def _state_value_estimator(model: BaseAlgorithm) -> Estimator | None:
    """``V(s)`` of an actor-critic model with a state-value critic, None for other models."""
    policy = model.policy
    has_critic = (isinstance(policy, ActorCriticPolicy) and not isinstance(policy, RecurrentActorCriticPolicy)) or (
        isinstance(policy, REINFORCEPolicy) and policy.value_baseline
    )
    if not has_critic:
        return None

    def state_value(obs: Any, actions: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return policy.predict_values(policy.obs_to_tensor(obs)[0]).flatten().cpu().numpy()  # type: ignore[operator]

    return state_value


def _action_value_estimator(model: BaseAlgorithm) -> Estimator | None:
    """``Q(s, a)`` of the value-based models (DQN, QR-DQN, FQI, tabular) and of SAC / TD3 / DDPG, None for others."""
    if isinstance(model, TabularAlgorithm):
        action_start = model.policy.action_start
        return lambda obs, actions: _taken(model.q_values(obs), actions, action_start)
    policy = model.policy

    def tensor(obs: Any) -> Any:
        return policy.obs_to_tensor(obs)[0]

    if isinstance(model, FQI) and isinstance(policy, CEMQPolicy):

        def critic(obs: Any, actions: np.ndarray) -> np.ndarray:
            # the critic takes the actions scaled to [-1, 1]; predict() returned them in the env's bounds
            scaled = th.as_tensor(policy.scale_action(np.asarray(actions)), device=model.device)
            with th.no_grad():
                return policy.q_value(tensor(obs), scaled).cpu().numpy()

        return critic
    if isinstance(model, FQI):
        return lambda obs, actions: _taken(model.q_values(obs), actions)
    critics = getattr(model, "critic", None)
    if isinstance(critics, ContinuousCritic) and isinstance(model.action_space, spaces.Box):

        def twin_critics(obs: Any, actions: np.ndarray) -> np.ndarray:
            # SAC / TD3 / DDPG: the critics take the actions scaled to [-1, 1]; the min is what their targets use
            scaled = th.as_tensor(policy.scale_action(np.asarray(actions)), device=model.device, dtype=th.float32)
            with th.no_grad():
                return th.cat(critics(tensor(obs), scaled), dim=1).min(dim=1).values.cpu().numpy()

        return twin_critics
    if isinstance(model, QRDQN):

        def quantiles(obs: Any, actions: np.ndarray) -> np.ndarray:
            with th.no_grad():
                # (batch, n_quantiles, n_actions) -> the mean of the quantiles is Q
                return _taken(model.quantile_net(tensor(obs)).mean(dim=1).cpu().numpy(), actions)

        return quantiles
    if isinstance(model, DQN):

        def q_net(obs: Any, actions: np.ndarray) -> np.ndarray:
            with th.no_grad():
                return _taken(model.q_net(tensor(obs)).cpu().numpy(), actions)

        return q_net
    return None


class QValueBiasCallback(_EvaluationCallback):
    """
    Every ``eval_freq`` calls, run ``n_eval_episodes`` episodes on the eval env and compare, at every visited step,
    the model's estimate ``Q(s_t, a_t)`` with the discounted return actually obtained from there,
    ``G_t = sum_{k >= t} gamma^(k - t) r_k``: the over- (positive) or under-estimation (negative) of the values.

    Logs ``eval/q_bias_mean`` (mean of ``Q(s_t, a_t) - G_t`` over all the steps of the episodes),
    ``eval/q_bias_std`` and ``eval/q_mean``; the last values are kept as ``last_q_bias_mean``, ``last_q_bias_std``
    and ``last_q_mean``, the per-step arrays as ``last_q_values`` and ``last_returns``.

    The estimates, by model:

    * stock ``DQN``: ``q_net(s)[a]``; QR-DQN (sb3-contrib): the mean of the quantiles of ``a``;
    * stock ``SAC``, ``TD3``, ``DDPG``: the minimum over their critics ``Q_i(s, a)`` (``a`` scaled to ``[-1, 1]``),
      the estimate their targets use (DDPG has one critic);
    * :class:`sb3_course.FQI`: ``q_values(s)[a]`` (Discrete actions), the critic ``Q(s, a)`` of the action scaled to
      ``[-1, 1]`` (Box actions);
    * the tabular models (:class:`sb3_course.QLearning`, ``SARSA``, ``ExpectedSARSA``): the table's ``Q(s, a)``;
    * actor-critic models with a state-value critic (stock ``A2C``, ``PPO``; :class:`sb3_course.REINFORCE` with
      ``baseline="value"``): ``V(s_t)`` in place of ``Q(s_t, a_t)``, under the same log keys; with the greedy
      actions (``deterministic=True``) it is the value of the stochastic policy the critic learned, compared with
      the return of the greedy one.

    Any other model raises a ``ValueError`` when training starts.

    What the return is:

    * it is **cut at the episode's end** by default: an episode truncated by a time limit has no reward after the cut,
      so the bias of its late steps is positive by construction (the estimate counts rewards the return cannot
      have): for episodes of length ``T`` that all hit the limit and a correct constant-reward ``Q``, the mean bias is
      about ``r / (T (1 - gamma)^2)``, e.g. +20 on CartPole-v1 with ``gamma=0.99``. With
      ``bootstrap_truncated=True`` the return of a truncated episode is completed with the model's own estimate at
      its final observation (``gamma^(T - t) Q(s_T, a_T)``, ``a_T`` the greedy action), as SB3's algorithms do at
      time-outs: the artefact is gone, but the tail is then the model's own value;
    * it is in the **training env's reward**, after its wrappers (e.g. clipped Atari rewards), and an episode is what
      the eval ``VecEnv`` calls one (with Atari's ``EpisodicLifeEnv``, a life);
    * when the training env normalizes rewards (``VecNormalize(norm_reward=True)``), the raw rewards are normalized
      with the training env's current statistics before discounting, since the values were fitted on them.

    :param eval_freq: evaluate every ``eval_freq`` calls (env steps of the vec env, as SB3's ``EvalCallback``)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env; None: built like the training env when training starts
        (:func:`make_eval_env_like`); its ``VecNormalize`` statistics are synced from training before each evaluation
    :param deterministic: act greedily during the evaluation
    :param verbose: 0 no output, 1 one line per evaluation
    :param gamma: discount of the returns; None: the model's ``gamma``
    :param bootstrap_truncated: complete the return of an episode truncated by a time limit with the model's
        estimate at its final observation (default: cut it there)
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
    ):
        super().__init__(eval_freq, n_eval_episodes, eval_env, deterministic, verbose)
        self.gamma = gamma
        self.bootstrap_truncated = bootstrap_truncated
        require(self, gamma is None or 0.0 <= gamma <= 1.0, "gamma", "None or a float in [0, 1]")
        self.last_q_bias_mean: float | None = None
        self.last_q_bias_std: float | None = None
        self.last_q_mean: float | None = None
        self.n_evaluations = 0
        self._estimate: Estimator | None = None
        self._gamma = 0.0

    def _init_callback(self) -> None:
        estimate = _action_value_estimator(self.model) or _state_value_estimator(self.model)
        if estimate is None:
            raise ValueError(f"QValueBiasCallback does not support {type(self.model).__name__}: supported are DQN, "
                             "QR-DQN, FQI, SAC, TD3, DDPG and the tabular QLearning/SARSA/ExpectedSARSA (Q(s, a)), and "
                             "actor-critic models with a state-value critic: A2C, PPO, REINFORCE with baseline='value' "
                             "(V(s))")  # fmt: skip
        model_gamma = getattr(self.model, "gamma", None)
        if self.gamma is None and model_gamma is None:
            raise ValueError(f"{type(self.model).__name__} has no gamma: give QValueBiasCallback(gamma=...)")
        self._estimate = estimate
        self._gamma = float(self.gamma if self.gamma is not None else model_gamma)  # type: ignore[arg-type]
        self._setup_eval_env()

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            self.evaluate()
            self.logger.record("eval/q_bias_mean", self.last_q_bias_mean)
            self.logger.record("eval/q_bias_std", self.last_q_bias_std)
            self.logger.record("eval/q_mean", self.last_q_mean)
            if self.verbose >= 1:
                print(f"Eval num_timesteps={self.num_timesteps}, Q bias={self.last_q_bias_mean:.2f} "
                      f"+/- {self.last_q_bias_std:.2f}, Q mean={self.last_q_mean:.2f}")  # fmt: skip
            self._dump()
        return True

    def evaluate(self) -> float:
        """
        Run the episodes of one evaluation now and update the ``last_*`` attributes (the logging is ``_on_step``'s).

        :return: the mean bias ``Q(s_t, a_t) - G_t`` over the steps of the episodes
        """
        assert self._estimate is not None, "the callback is initialised when training starts"
        env = self._sync_eval_env()
        episodes = self._run_episodes(env)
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

    def _tail(self, final_observation: Any) -> float:
        """The model's estimate at the final observation of a truncated episode, with its greedy action."""
        assert self._estimate is not None
        if isinstance(final_observation, dict):
            batch: Any = {key: np.asarray(value)[None] for key, value in final_observation.items()}
        else:
            batch = np.asarray(final_observation)[None]
        action, _ = self.model.predict(batch, deterministic=True)
        return float(self._estimate(batch, action)[0])

    def _run_episodes(self, env: VecEnv) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """
        :return: the estimates and the rewards (those the values were fitted on) of each step of each finished
            episode, and the estimate that completes its return (0 unless ``bootstrap_truncated`` and truncated)
        """
        assert self._estimate is not None
        n_envs = env.num_envs
        # as SB3's evaluate_policy: the episodes are spread evenly over the envs
        targets = np.array([(self.n_eval_episodes + i) // n_envs for i in range(n_envs)])
        counts = np.zeros(n_envs, dtype=np.int64)
        running: list[tuple[list[float], list[float]]] = [([], []) for _ in range(n_envs)]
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
            for i in np.flatnonzero(counts < targets):
                running[i][0].append(float(estimates[i]))
                running[i][1].append(float(rewards[i]))
                if dones[i]:
                    truncated = infos[i].get("TimeLimit.truncated", False)
                    tail = self._tail(infos[i]["terminal_observation"]) if self.bootstrap_truncated and truncated else 0.0
                    episodes.append((np.array(running[i][0]), np.array(running[i][1]), tail))
                    running[i] = ([], [])
                    counts[i] += 1
            episode_starts = dones
        return episodes


class SolvedCallback(_EvaluationCallback):
    """
    Record the first timestep at which the evaluation's mean episode reward reaches ``threshold``: ``solved_at``
    (None until then), logged as ``eval/solved_at`` at every evaluation once solved; with ``stop_training=True``,
    training stops there.

    Standalone, it evaluates every ``eval_freq`` calls with SB3's ``evaluate_policy`` on its eval env (given, or
    built like the training env, see :func:`make_eval_env_like`). As ``callback_after_eval=`` of an SB3
    ``EvalCallback`` it evaluates nothing itself and reads the parent's ``last_mean_reward`` after each of its
    evaluations (as SB3's ``StopTrainingOnRewardThreshold`` does), so ``eval_freq``, ``n_eval_episodes``,
    ``eval_env`` and ``deterministic`` are the parent's.

    :param threshold: the mean episode reward that solves the task; None: the env spec's ``reward_threshold``
        (of the training env's first sub-env), a ``ValueError`` when training starts if it has none
    :param eval_freq: evaluate every ``eval_freq`` calls (env steps of the vec env, as SB3's ``EvalCallback``)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env; None: built like the training env when training starts
    :param stop_training: stop training at the first evaluation that reaches the threshold
    :param deterministic: evaluate the deterministic (greedy) actions
    :param verbose: 0 no output, 1 a line when solved
    """

    def __init__(
        self,
        threshold: float | None = None,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 5,
        eval_env: gym.Env | VecEnv | None = None,
        stop_training: bool = False,
        deterministic: bool = True,
        verbose: int = 0,
    ):
        super().__init__(eval_freq, n_eval_episodes, eval_env, deterministic, verbose)
        self.threshold = threshold
        require(self, threshold is None or isinstance(threshold, numbers.Real), "threshold", "None or a number")
        self.stop_training = stop_training
        self.solved_at: int | None = None
        self.last_mean_reward: float | None = None
        # the threshold in use: ``threshold``, or the env spec's once training starts
        self.reward_threshold: float | None = float(threshold) if threshold is not None else None

    def _init_callback(self) -> None:
        if self.threshold is None:
            spec = first_env_spec(self.training_env) if self.training_env is not None else None
            if spec is None or spec.reward_threshold is None:
                env_name = "the training env" if spec is None else spec.id
                raise ValueError(f"SolvedCallback(threshold=None) reads the env spec's reward_threshold, but {env_name} "
                                 "has none: give threshold=")  # fmt: skip
            self.reward_threshold = float(spec.reward_threshold)
        if self.parent is None:
            self._setup_eval_env()
        elif not hasattr(self.parent, "last_mean_reward"):
            raise ValueError(
                f"SolvedCallback as a child callback needs an EvalCallback parent, not {type(self.parent).__name__}"
            )

    def _on_step(self) -> bool:
        if self.parent is not None:
            # called by the parent EvalCallback after each of its evaluations
            mean_reward = float(self.parent.last_mean_reward)  # type: ignore[attr-defined]
        elif self.n_calls % self.eval_freq == 0:
            mean_reward, _ = evaluate_policy(  # type: ignore[assignment]
                self.model, self._sync_eval_env(), n_eval_episodes=self.n_eval_episodes, deterministic=self.deterministic
            )
        else:
            return True
        self.last_mean_reward = float(mean_reward)
        assert self.reward_threshold is not None, "the threshold is read when training starts"
        if self.solved_at is None and mean_reward >= self.reward_threshold:
            self.solved_at = self.num_timesteps
            if self.verbose >= 1:
                print(f"Solved at num_timesteps={self.solved_at}: mean reward {mean_reward:.2f} >= {self.reward_threshold}")
        if self.solved_at is not None:
            self.logger.record("eval/solved_at", self.solved_at)
            if self.parent is None:
                self._dump()
        return not (self.stop_training and self.solved_at is not None)


# ---- dataset recorder -----------------------------------------------------------------------------------------------


Observation = np.ndarray | dict[str, np.ndarray]


def _row(batch: Any, index: int) -> Observation:
    """The ``index``-th env's entry of a vec env's batch, copied (vec envs may reuse their buffers)."""
    if isinstance(batch, dict):
        return {key: np.array(value[index]) for key, value in batch.items()}
    return np.array(batch[index])


def _copy(obs: Any) -> Observation:
    if isinstance(obs, dict):
        return {key: np.array(value) for key, value in obs.items()}
    return np.array(obs)


def _stack(rows: list[Any], space: spaces.Space) -> Observation:
    """The rows stacked in an array of the space's dtype (un-normalized terminal observations come as float64)."""
    if isinstance(space, spaces.Dict):
        return {key: _stack([row[key] for row in rows], subspace) for key, subspace in space.spaces.items()}  # type: ignore[misc]
    return np.asarray(np.stack(rows), dtype=space.dtype)


@dataclass
class _Episode:
    """An episode being recorded in one env: ``observations`` has one more entry than the other lists."""

    observations: list[Observation]
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.actions)

    def to_buffer(self, terminated: bool, truncated: bool, observation_space: spaces.Space, action_space: spaces.Space) -> Any:
        """:return: Minari's ``EpisodeBuffer`` of the episode (``T + 1`` observations, ``T`` of the rest)"""
        from minari.data_collector import EpisodeBuffer

        terminations, truncations = np.zeros(len(self), dtype=bool), np.zeros(len(self), dtype=bool)
        terminations[-1], truncations[-1] = terminated, truncated
        return EpisodeBuffer(
            observations=_stack(self.observations, observation_space),
            actions=_stack(self.actions, action_space),
            rewards=np.array(self.rewards),
            terminations=terminations,
            truncations=truncations,
        )


class DatasetRecorderCallback(BaseCallback):
    """
    Record every transition the algorithm collects, in every env of its ``VecEnv``, into a local Minari dataset
    (under ``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), written with Minari's own API
    (``create_dataset_from_buffers``, then ``update_dataset_from_buffer``). It loads back with
    :func:`sb3_course.offline.datasets.load_dataset`, e.g. as the offline dataset of ``FQI(..., dataset=dataset_id)``.

    Works with every algorithm that fires the callback after each env step with its locals: SB3's on-policy (A2C,
    PPO, :class:`sb3_course.REINFORCE`) and off-policy algorithms (DQN, SAC, online :class:`sb3_course.FQI`) and the
    tabular ones. What is recorded, per env:

    * the observations the model acted on (after the vec wrappers: stacked, transposed), with the **terminal
      observation** (``infos[i]["terminal_observation"]``, not the reset one) closing each episode; the first one is
      the model's ``_last_obs`` when training starts;
    * the **action the env received**: clipped to the bounds (on-policy ``Box``), not the ``[-1, 1]``-scaled one
      stored in SB3's replay buffers (off-policy);
    * the reward, ``terminated`` and ``truncated`` (``infos[i]["TimeLimit.truncated"]``);
    * with ``VecNormalize``, the **original** observations and rewards (the terminal observation is un-normalized,
      as SB3's replay buffer does). ``VecNormalize`` must then be the outermost wrapper that changes observations.

    Finished episodes are buffered and written once they hold ``flush_every`` transitions, so memory stays bounded
    (plus the episodes still running). At the end of each ``learn()`` call everything is written, and the **episodes
    still running are written as truncated**: the end of training cut them (a later ``learn()`` that does not reset
    the env then starts new episodes from where they were cut). The dataset's spaces are the model's.

    A ``dataset_id`` that already exists is refused when training starts, unless this same callback created it: a
    second ``learn()`` call with the same callback appends to the dataset.

    :param dataset_id: Minari dataset id, ``(namespace/)name-vN``, e.g. ``"cartpole/ppo-v0"``
    :param flush_every: write the finished episodes once they hold this many transitions
    :param algorithm_name: stored in the metadata; None: the model's class name
    :param author: stored in the metadata
    :param author_email: stored in the metadata
    :param code_permalink: stored in the metadata
    :param description: stored in the metadata; None: a line naming the algorithm and the env
    :param jpeg_encoding: let Minari store image observations as JPEG (lossy); False: raw arrays
    :param verbose: 0 no output, 1 a line per write
    """

    def __init__(
        self,
        dataset_id: str,
        flush_every: int = 10_000,
        algorithm_name: str | None = None,
        author: str | None = None,
        author_email: str | None = None,
        code_permalink: str | None = None,
        description: str | None = None,
        jpeg_encoding: bool = False,
        verbose: int = 0,
    ):
        from minari.dataset.minari_dataset import parse_dataset_id

        super().__init__(verbose=verbose)
        self.dataset_id = dataset_id
        self.flush_every = flush_every
        require(self, isinstance(dataset_id, str), "dataset_id", "a string '(namespace/)name-vN'")
        try:
            parse_dataset_id(dataset_id)
        except ValueError as error:
            raise ValueError(
                f"Invalid dataset_id={dataset_id!r}: expected '(namespace/)name-vN', e.g. 'cartpole/ppo-v0'"
            ) from error
        require_positive_int(self, "flush_every")
        self.algorithm_name = algorithm_name
        self.metadata = dict(author=author, author_email=author_email, code_permalink=code_permalink)
        self.description = description
        self.jpeg_encoding = jpeg_encoding
        self.dataset: Any = None
        self.n_flushes = 0
        self.n_episodes_written = 0
        self.n_steps_written = 0
        self._running: list[_Episode] = []
        self._finished: list[Any] = []
        self._n_finished_steps = 0
        self._normalize: VecNormalize | None = None

    def _init_callback(self) -> None:
        from minari.storage.datasets_root_dir import get_dataset_path

        name = type(self.model).__name__
        if getattr(self.model, "offline", False):
            raise ValueError(f"DatasetRecorderCallback has nothing to record: this {name} learns offline (dataset=)")
        if self.dataset is None and os.path.exists(get_dataset_path(self.dataset_id)):
            root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
            raise ValueError(f"A local Minari dataset {self.dataset_id!r} already exists (in {root}): choose another "
                             "dataset_id or delete it (minari.delete_dataset)")  # fmt: skip
        self._normalize = self.model.get_vec_normalize_env()
        self._check_normalize_is_outermost()

    def _check_normalize_is_outermost(self) -> None:
        normalize, env = self._normalize, self.training_env
        while normalize is not None and env is not normalize:
            assert isinstance(env, VecEnvWrapper)
            if isinstance(env, (VecFrameStack, VecTransposeImage)) or env.observation_space != normalize.observation_space:
                raise ValueError(f"DatasetRecorderCallback records the original observations of VecNormalize, but "
                                 f"{type(env).__name__} changes them on top of it: record without VecNormalize")  # fmt: skip
            env = env.venv

    def _on_training_start(self) -> None:
        last_obs = self.model._last_obs if self._normalize is None else self._normalize.get_original_obs()
        if last_obs is None:
            raise ValueError(f"DatasetRecorderCallback: {type(self.model).__name__} has no last observation")
        self._running = [_Episode([_row(last_obs, i)]) for i in range(self.training_env.num_envs)]

    def _env_actions(self) -> np.ndarray:
        """The actions the env received at this step."""
        if isinstance(self.model, TabularAlgorithm):
            # table indices in locals; the env got them shifted by the action space's start
            return self.locals["actions"] + self.model.policy.action_start
        # on-policy: the Box actions clipped (or unscaled) to the bounds; off-policy: `actions` is unscaled
        return self.locals["clipped_actions"] if "clipped_actions" in self.locals else self.locals["actions"]

    def _check_locals(self) -> None:
        missing = [key for key in ("new_obs", "rewards", "dones", "infos", "actions") if key not in self.locals]
        if missing:
            raise ValueError(
                f"DatasetRecorderCallback needs the per-step locals of a collection loop (missing: {', '.join(missing)}); "
                f"{type(self.model).__name__} does not fire the callback that way"
            )

    def _on_step(self) -> bool:
        if self.n_calls == 1:  # the locals are those of the same loop at every step
            self._check_locals()
        new_obs, rewards = self.locals["new_obs"], self.locals["rewards"]
        dones, infos = self.locals["dones"], self.locals["infos"]
        if self._normalize is not None:
            new_obs, rewards = self._normalize.get_original_obs(), self._normalize.get_original_reward()
        actions = self._env_actions()
        for i, episode in enumerate(self._running):
            episode.actions.append(np.array(actions[i]))
            episode.rewards.append(rewards[i])
            if dones[i]:
                self._finish(i, infos[i])
                self._running[i] = _Episode([_row(new_obs, i)])
            else:
                episode.observations.append(_row(new_obs, i))
        if self._n_finished_steps >= self.flush_every:
            self.flush()
        return True

    def _finish(self, index: int, info: dict[str, Any]) -> None:
        if "terminal_observation" not in info:
            raise ValueError("DatasetRecorderCallback needs infos[i]['terminal_observation'] at the end of an episode")
        terminal = info["terminal_observation"]
        if self._normalize is not None:
            # VecNormalize normalized it in the infos
            terminal = self._normalize.unnormalize_obs(terminal)
        episode = self._running[index]
        episode.observations.append(_copy(terminal))
        truncated = bool(info.get("TimeLimit.truncated", False))
        self._finished.append(
            episode.to_buffer(not truncated, truncated, self.model.observation_space, self.model.action_space)
        )
        self._n_finished_steps += len(episode)

    def _on_training_end(self) -> None:
        # the end of training cuts the running episodes: written as truncated (idempotent: the zoo calls it again)
        for episode in self._running:
            if len(episode) > 0:
                self._finished.append(episode.to_buffer(False, True, self.model.observation_space, self.model.action_space))
        self._running = []
        self.flush()

    def flush(self) -> None:
        """Write the finished episodes buffered so far (creating the dataset at the first write)."""
        if not self._finished:
            return
        import minari

        buffers, self._finished = self._finished, []
        if self.dataset is None:
            with warnings.catch_warnings():
                # Minari asks for metadata we may not have (author, code_permalink, ...)
                warnings.filterwarnings("ignore", message=r".*(is set to None|env_spec is None)", category=UserWarning)
                self.dataset = minari.create_dataset_from_buffers(
                    dataset_id=self.dataset_id,
                    buffer=buffers,
                    env=self._dataset_env_spec(),
                    algorithm_name=self.algorithm_name or type(self.model).__name__,
                    observation_space=self.model.observation_space,
                    action_space=self.model.action_space,
                    description=self.description or self._default_description(),
                    jpeg_encoding=self.jpeg_encoding,
                    **self.metadata,  # type: ignore[arg-type]
                )
        else:
            self.dataset.update_dataset_from_buffer(buffers)
        n_steps = int(sum(len(buffer) for buffer in buffers))
        self.n_flushes += 1
        self.n_episodes_written += len(buffers)
        self.n_steps_written += n_steps
        self._n_finished_steps = 0
        if self.verbose >= 1:
            print(f"Wrote {len(buffers)} episodes ({n_steps} steps) to the Minari dataset {self.dataset_id!r}")

    def _dataset_env_spec(self) -> EnvSpec | None:
        """The training env's spec, with its recorded wrappers, for the metadata (None when it cannot be re-made)."""
        spec = first_env_spec(self.training_env)
        rebuilt = rebuildable_spec(spec, keep_monitor=False) if spec is not None else None
        if rebuilt is None:
            return None
        try:
            rebuilt.to_json()
            gym.make(rebuilt).close()
        except Exception:
            return None
        return rebuilt

    def _default_description(self) -> str:
        spec = first_env_spec(self.training_env)
        env_name = spec.id if spec is not None else "an env without a registered id"
        return (f"Every transition collected by {type(self.model).__name__} while it trained on {env_name} "
                f"({self.training_env.num_envs} envs), recorded by sb3_course.callbacks.DatasetRecorderCallback; "
                "episodes still running at the end of a learn() call are cut there, as truncated")  # fmt: skip
