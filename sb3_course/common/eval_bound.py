"""
The bound on an evaluation episode's length: an evaluation env without a time limit of its own stops an episode
after ``eval_max_episode_steps`` steps (default 10_000), through gymnasium's ``TimeLimit``, so that an evaluation
ends even when the greedy policy loops (e.g. walks into a wall of CliffWalking-v1 forever). The cut episode is
truncated, as gymnasium's time limits truncate, and a warning names the env and the bound. An env with a limit of
its own (``spec.max_episode_steps``, a ``TimeLimit`` wrapper) keeps it. Training envs are never bounded here.

Used by our evaluation callbacks (``eval_max_episode_steps=``), ``sb3_course.offline.evaluate`` and, through
:mod:`sb3_course.launcher.eval_limit`, the launcher's ``--eval-max-episode-steps N`` (train's ``EvalCallback``, ``enjoy``,
``record-video``, and ``compare`` through train).
"""

import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any, SupportsFloat

import gymnasium as gym
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_course.common.checks import require_int

__all__ = [
    "DEFAULT_EVAL_MAX_EPISODE_STEPS",
    "EvalEpisodeCutWarning",
    "EvalTimeLimit",
    "bound_eval_env",
    "bound_eval_vec_env",
    "bounded_env_factory",
    "check_eval_max_episode_steps",
    "default_eval_max_episode_steps",
    "eval_max_episode_steps_default",
    "has_time_limit",
    "resolve_eval_max_episode_steps",
]

DEFAULT_EVAL_MAX_EPISODE_STEPS = 10_000
# the bound that ``eval_max_episode_steps=None`` stands for: the default, or the launcher's option while it runs
_current_default = DEFAULT_EVAL_MAX_EPISODE_STEPS


class EvalEpisodeCutWarning(UserWarning):
    """An evaluation episode was cut at the bound (its env has no time limit of its own)."""


def check_eval_max_episode_steps(value: Any, name: str = "eval_max_episode_steps") -> int:
    """
    :param value: the bound to check
    :param name: its name in the error
    :return: the bound, an int
    :raises ValueError: naming the value, unless it is an integer >= 1 (not a bool, not a float)
    """
    require_int({name: value}, name, 1)
    return int(value)


def default_eval_max_episode_steps() -> int:
    """:return: the bound of ``eval_max_episode_steps=None``: 10_000, or ``--eval-max-episode-steps`` under the launcher"""
    return _current_default


@contextmanager
def eval_max_episode_steps_default(max_episode_steps: int) -> Iterator[None]:
    """
    Within the block, ``eval_max_episode_steps=None`` stands for ``max_episode_steps`` (how the launcher's option
    reaches the callbacks of a yml entry, which the zoo builds itself).

    :param max_episode_steps: the bound
    """
    global _current_default
    saved, _current_default = _current_default, check_eval_max_episode_steps(max_episode_steps)
    try:
        yield
    finally:
        _current_default = saved


def resolve_eval_max_episode_steps(value: int | None) -> int:
    """:return: ``value`` checked, or the current default for None"""
    return default_eval_max_episode_steps() if value is None else check_eval_max_episode_steps(value)


def _layers(env: gym.Env) -> Iterator[gym.Env]:
    """``env`` and every env it wraps, outermost first."""
    layer: Any = env
    while True:
        yield layer
        if not isinstance(layer, gym.Wrapper):
            return
        layer = layer.env


def has_time_limit(env: gym.Env) -> bool:
    """:return: whether ``env`` has a time limit of its own: a ``spec.max_episode_steps`` or a ``TimeLimit`` wrapper"""
    spec = env.spec
    return (spec is not None and spec.max_episode_steps is not None) or any(
        isinstance(layer, TimeLimit) for layer in _layers(env)
    )


def _env_name(env: gym.Env) -> str:
    return env.spec.id if env.spec is not None else type(env.unwrapped).__name__


class EvalTimeLimit(TimeLimit):
    """
    gymnasium's ``TimeLimit`` for an evaluation: the episode is truncated after ``max_episode_steps`` steps, and the
    first cut warns (:class:`EvalEpisodeCutWarning`), naming the env and the bound.

    :param env: the evaluation env, without a time limit of its own
    :param max_episode_steps: the bound
    """

    def __init__(self, env: gym.Env, max_episode_steps: int):
        super().__init__(env, check_eval_max_episode_steps(max_episode_steps))
        self._warned = False

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = super().step(action)
        if truncated and not terminated and self._elapsed_steps == self._max_episode_steps and not self._warned:
            self._warned = True
            warnings.warn(
                f"An evaluation episode of {_env_name(self.env)} was cut after {self._max_episode_steps} steps, "
                "reported as truncated: the env has no time limit of its own, and evaluations stop an episode at "
                "eval_max_episode_steps (--eval-max-episode-steps N)",
                EvalEpisodeCutWarning,
                stacklevel=2,
            )
        return observation, reward, terminated, truncated, info


def bound_eval_env(env: gym.Env, max_episode_steps: int | None = None) -> gym.Env:
    """
    ``env`` with the evaluation bound, unless it has a time limit of its own (:func:`has_time_limit`). The bound goes
    beneath the outermost ``Monitor`` of ``env`` (changing ``env`` in place), so that the ``Monitor`` sees the cut
    episode end, as SB3's ``evaluate_policy`` counts the ``Monitor``'s episodes; on top when there is none.

    :param env: the evaluation env
    :param max_episode_steps: the bound; None: :func:`default_eval_max_episode_steps`
    :return: the bounded env (``env`` itself where it has a limit or a ``Monitor``)
    """
    bound = resolve_eval_max_episode_steps(max_episode_steps)
    if has_time_limit(env):
        return env
    monitor = next((layer for layer in _layers(env) if isinstance(layer, Monitor)), None)
    if monitor is None:
        return EvalTimeLimit(env, bound)
    monitor.env = EvalTimeLimit(monitor.env, bound)
    return env


def _bottom(venv: VecEnv) -> VecEnv:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def bound_eval_vec_env(venv: VecEnv, max_episode_steps: int | None = None) -> VecEnv:
    """
    The sub-envs of ``venv`` without a time limit of their own bounded in place (:func:`bound_eval_env`), for an eval
    ``VecEnv`` given ready-made. A ``SubprocVecEnv``'s sub-envs cannot be changed: where one has no time limit, a
    warning says its episodes are unbounded (make its envs with :func:`bounded_env_factory`).

    :param venv: the evaluation ``VecEnv``
    :param max_episode_steps: the bound; None: :func:`default_eval_max_episode_steps`
    :return: ``venv``
    """
    bound = resolve_eval_max_episode_steps(max_episode_steps)
    bottom = _bottom(venv)
    if isinstance(bottom, DummyVecEnv):
        for i, env in enumerate(bottom.envs):
            bottom.envs[i] = bound_eval_env(env, bound)
        return venv
    limits = [spec is not None and spec.max_episode_steps is not None for spec in venv.get_attr("spec")]
    if not all(has or limit for has, limit in zip(venv.env_is_wrapped(TimeLimit), limits, strict=True)):
        warnings.warn(
            f"The eval env's {type(bottom).__name__} sub-envs have no time limit and cannot be bounded in place: their "
            "evaluation episodes are unbounded (make them with sb3_course.common.eval_bound.bounded_env_factory)",
            EvalEpisodeCutWarning,
            stacklevel=2,
        )
    return venv


def _make_bounded(make_env: str | Callable[..., gym.Env], bound: int, /, **kwargs: Any) -> gym.Env:
    # (positional-only: ``max_episode_steps`` may be one of the env's keyword arguments, for gym.make)
    env = gym.make(make_env, **kwargs) if isinstance(make_env, str) else make_env(**kwargs)
    # (an env of the old gym API is left as it is: SB3 converts it afterwards)
    return bound_eval_env(env, bound) if isinstance(env, gym.Env) else env


def bounded_env_factory(
    make_env: str | Callable[..., gym.Env], max_episode_steps: int | None = None
) -> Callable[..., gym.Env]:
    """
    ``make_env`` with the evaluation bound (:func:`bound_eval_env`): an env factory for SB3's ``make_vec_env``, whose
    ``Monitor`` then wraps the bounded env; picklable where ``make_env`` is (by cloudpickle, for a ``SubprocVecEnv``).

    :param make_env: an env id (made by ``gym.make``) or a callable returning the env from keyword arguments
    :param max_episode_steps: the bound; None: :func:`default_eval_max_episode_steps` now
    :return: the factory, called with the env's keyword arguments
    """
    return partial(_make_bounded, make_env, resolve_eval_max_episode_steps(max_episode_steps))
