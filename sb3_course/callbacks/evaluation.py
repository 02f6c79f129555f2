"""
The callbacks that evaluate the model on an eval env every ``eval_freq`` calls: their base,
:class:`EvaluationCallback`, and :class:`SolvedCallback` (see docs/algorithms/callbacks.md).
"""

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, unwrap_vec_normalize

from sb3_course.common.checks import require_bool, require_float, require_int
from sb3_course.common.eval_bound import bound_eval_env, bound_eval_vec_env, resolve_eval_max_episode_steps
from sb3_course.common.eval_env import first_env_spec, make_eval_env_like, sync_normalization

__all__ = ["EvaluationCallback", "SolvedCallback"]


class EvaluationCallback(BaseCallback):
    """
    Base of the callbacks that evaluate the model every ``eval_freq`` calls on an eval env, given or built like the
    training env when training starts (:func:`sb3_course.common.eval_env.make_eval_env_like`, seeded with the model's
    seed), with the training env's ``VecNormalize`` statistics synced before each evaluation. An evaluation episode
    of an env without a time limit of its own stops after ``eval_max_episode_steps`` steps, truncated, with a warning
    (:mod:`sb3_course.common.eval_bound`).

    :param eval_freq: evaluate every ``eval_freq`` calls of the callback (env steps of the vec env, as SB3's
        ``EvalCallback``: ``eval_freq * n_envs`` timesteps)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env (a ``gym.Env`` is wrapped in a ``DummyVecEnv``); None: built like the training env
    :param deterministic: evaluate the deterministic (greedy) actions
    :param verbose: 0 no output, 1 one line per evaluation
    :param eval_max_episode_steps: the most steps of an evaluation episode where the eval env has no time limit of
        its own; None: 10_000, or the launcher's ``--eval-max-episode-steps``. A given ``gym.Env``, or the sub-envs of
        a given ``DummyVecEnv``, get the bound in place (beneath their ``Monitor``)
    """

    eval_env: VecEnv | None

    def __init__(
        self,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 5,
        eval_env: gym.Env | VecEnv | None = None,
        deterministic: bool = True,
        verbose: int = 0,
        eval_max_episode_steps: int | None = None,
    ):
        super().__init__(verbose=verbose)
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self.deterministic = deterministic
        for name in ("eval_freq", "n_eval_episodes"):
            require_int(self, name, 1)
        require_bool(self, "deterministic")
        require_int(self, "verbose", 0)
        self.eval_max_episode_steps = resolve_eval_max_episode_steps(eval_max_episode_steps)
        if eval_env is not None and not isinstance(eval_env, (gym.Env, VecEnv)):
            raise ValueError(f"Invalid eval_env={eval_env!r}: expected a gym.Env, a VecEnv or None")
        if isinstance(eval_env, gym.Env):
            # as SB3's EvalCallback
            bounded = bound_eval_env(eval_env, self.eval_max_episode_steps)
            eval_env = DummyVecEnv([lambda: bounded])
        elif eval_env is not None:
            bound_eval_vec_env(eval_env, self.eval_max_episode_steps)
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
                self.eval_env = make_eval_env_like(training_env, self.model.seed, self.eval_max_episode_steps)
                self._built_from = training_env
            return
        assert self.eval_env is not None
        if self.eval_env.action_space != training_env.action_space:
            raise ValueError(
                f"The eval env's action space {self.eval_env.action_space} is not the training env's "
                f"{training_env.action_space}"
            )
        normalize = unwrap_vec_normalize(training_env)
        if normalize is not None and normalize.norm_obs and unwrap_vec_normalize(self.eval_env) is None:
            raise ValueError(
                "The training env normalizes its observations (VecNormalize) but the eval env does not: "
                "wrap it in VecNormalize(eval_env, training=False, norm_reward=False)"
            )

    def _sync_eval_env(self) -> VecEnv:
        """:return: the eval env, with the training env's normalization statistics"""
        assert self.eval_env is not None, "the eval env is built when training starts"
        sync_normalization(self.training_env, self.eval_env)
        return self.eval_env

    def _dump(self) -> None:
        # as SB3's EvalCallback: the evaluation is printed with its timestep
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)


class SolvedCallback(EvaluationCallback):
    """
    Record the first timestep at which the evaluation's mean episode reward reaches ``threshold``: ``solved_at``
    (None until then), logged as ``eval/solved_at`` at every evaluation once solved; with ``stop_training=True``,
    training stops there.

    Standalone, it evaluates with SB3's ``evaluate_policy``; as ``callback_after_eval=`` of an SB3 ``EvalCallback`` it
    reads the parent's ``last_mean_reward`` after each of its evaluations (as ``StopTrainingOnRewardThreshold``), and
    ``eval_freq``, ``n_eval_episodes``, ``eval_env`` and ``deterministic`` are the parent's.

    :param threshold: the mean episode reward that solves the task; None: the env spec's ``reward_threshold``
        (of the training env's first sub-env), a ``ValueError`` when training starts if it has none
    :param eval_freq: evaluate every ``eval_freq`` calls (env steps of the vec env, as SB3's ``EvalCallback``)
    :param n_eval_episodes: episodes per evaluation
    :param eval_env: the eval env; None: built like the training env when training starts
    :param stop_training: stop training at the first evaluation that reaches the threshold
    :param deterministic: evaluate the deterministic (greedy) actions
    :param verbose: 0 no output, 1 a line when solved
    :param eval_max_episode_steps: the most steps of an evaluation episode where the eval env has no time limit of
        its own (see :class:`EvaluationCallback`); None: 10_000, or the launcher's ``--eval-max-episode-steps``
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
        eval_max_episode_steps: int | None = None,
    ):
        super().__init__(eval_freq, n_eval_episodes, eval_env, deterministic, verbose, eval_max_episode_steps)
        self.threshold = threshold
        self.stop_training = stop_training
        require_float(self, "threshold", allow_none=True, noun="number")
        require_bool(self, "stop_training")
        self.solved_at: int | None = None
        self.last_mean_reward: float | None = None
        # the threshold in use: ``threshold``, or the env spec's once training starts
        self.reward_threshold: float | None = float(threshold) if threshold is not None else None

    def _init_callback(self) -> None:
        if self.threshold is None:
            spec = first_env_spec(self.training_env) if self.training_env is not None else None
            if spec is None or spec.reward_threshold is None:
                env_name = "the training env" if spec is None else spec.id
                raise ValueError(
                    f"SolvedCallback(threshold=None) reads the env spec's reward_threshold, but {env_name} "
                    "has none: give threshold="
                )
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
