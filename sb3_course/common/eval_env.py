"""
An eval env built like a training ``VecEnv``, for callbacks that must work from a bare zoo yml entry (the zoo
constructs them before any env exists): :func:`make_eval_env_like`, public as ``sb3_course.callbacks.make_eval_env_like``
(see docs/algorithms/callbacks.md).
"""

import copy
import dataclasses
import inspect
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec, load_env_creator
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecExtractDictObs,
    VecFrameStack,
    VecNormalize,
    VecTransposeImage,
    unwrap_vec_normalize,
)
from stable_baselines3.common.vec_env.stacked_observations import StackedObservations

from sb3_course.common.eval_bound import bound_eval_env

__all__ = ["first_env_spec", "make_eval_env_like", "rebuildable_spec", "sync_normalization"]

_MONITOR_ENTRY_POINT = f"{Monitor.__module__}:{Monitor.__name__}"
ASK_FOR_EVAL_ENV = "pass eval_env= explicitly (an env wrapped like the training env)"


def _takes_only_env(entry_point: str) -> bool:
    """Whether the wrapper class at ``entry_point`` is constructed from the wrapped env alone (nothing to record)."""
    try:
        parameters = list(inspect.signature(load_env_creator(entry_point)).parameters.values())
    except (ImportError, AttributeError, ValueError, TypeError):
        return False
    return len(parameters) == 1 and parameters[0].kind in (parameters[0].POSITIONAL_OR_KEYWORD, parameters[0].POSITIONAL_ONLY)


def rebuildable_spec(spec: EnvSpec, keep_monitor: bool) -> EnvSpec | None:
    """
    ``spec`` with every wrapper of ``spec.additional_wrappers`` made re-creatable by ``gym.make``, or None.

    gymnasium records the constructor arguments of the wrappers that inherit from ``RecordConstructorArgs``; the
    others have ``kwargs=None`` and ``gym.make`` refuses them. Two of those are still re-created faithfully: SB3's
    ``Monitor`` (without its log file: the eval env must not write into the training's monitor file) and wrappers
    whose constructor takes the env alone (e.g. :class:`sb3_course.wrappers.OneHotObservation`).

    :param spec: the spec of a (wrapped) env
    :param keep_monitor: keep SB3's ``Monitor`` where it was (False: drop it)
    :return: the spec, or None when a wrapper's arguments are unknown (SB3's ``AtariWrapper``, ...)
    """
    wrappers = []
    for wrapper in spec.additional_wrappers:
        if wrapper.entry_point == _MONITOR_ENTRY_POINT:
            if keep_monitor:
                wrappers.append(dataclasses.replace(wrapper, kwargs={}))
        elif wrapper.kwargs is not None:
            wrappers.append(wrapper)
        elif _takes_only_env(str(wrapper.entry_point)):
            wrappers.append(dataclasses.replace(wrapper, kwargs={}))
        else:
            return None
    return dataclasses.replace(spec, additional_wrappers=tuple(wrappers))


def first_env_spec(venv: VecEnv) -> EnvSpec | None:
    try:
        return venv.get_attr("spec", indices=[0])[0]
    except (AttributeError, IndexError):
        return None


def _bottom(venv: VecEnv) -> VecEnv:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def _vec_wrappers(venv: VecEnv) -> list[VecEnvWrapper]:
    """The ``VecEnvWrapper`` chain of ``venv``, outermost first."""
    wrappers = []
    while isinstance(venv, VecEnvWrapper):
        wrappers.append(venv)
        venv = venv.venv
    return wrappers


def _copy_without_log_files(env: gym.Env) -> gym.Env:
    """A deep copy of ``env`` whose ``Monitor`` layers write no file (their results writers are not copied)."""
    memo: dict[int, Any] = {}
    layer: Any = env
    while True:
        if isinstance(layer, Monitor) and layer.results_writer is not None:
            memo[id(layer.results_writer)] = None
        if not isinstance(layer, gym.Wrapper):
            break
        layer = layer.env
    return copy.deepcopy(env, memo)


def _make_single_env(training_env: VecEnv) -> gym.Env:
    """One gym env like a sub-env of ``training_env``: from its spec when faithful, else a copy; see make_eval_env_like."""
    base = _bottom(training_env)
    spec = first_env_spec(training_env)
    reason = "its sub-envs have no spec"
    if spec is not None:
        rebuilt = rebuildable_spec(spec, keep_monitor=True)
        reason = f"a wrapper of {spec.id} does not record its arguments"
        if rebuilt is not None:
            try:
                env = gym.make(rebuilt)
                if env.observation_space == base.observation_space and env.action_space == base.action_space:
                    return env
                env.close()
                reason = f"gym.make({spec.id}) with the recorded wrappers gives other spaces than the training env"
            except Exception as error:
                reason = f"gym.make({spec.id}) failed: {error}"
    if not isinstance(base, DummyVecEnv):
        raise ValueError(
            f"Cannot build an eval env like the training env: {reason}, and {type(base).__name__} "
            f"sub-envs cannot be copied; {ASK_FOR_EVAL_ENV}"
        )
    try:
        return _copy_without_log_files(base.envs[0])
    except Exception as error:
        raise ValueError(
            f"Cannot build an eval env like the training env: {reason}, and copying its first sub-env "
            f"failed ({error}); {ASK_FOR_EVAL_ENV}"
        ) from error


def _channels_order(stacked: StackedObservations) -> str | dict[str, Any]:
    if hasattr(stacked, "sub_stacked_observations"):
        return {key: _channels_order(sub) for key, sub in stacked.sub_stacked_observations.items()}
    return "first" if stacked.channels_first else "last"


def _mirror(wrapper: VecEnvWrapper, venv: VecEnv) -> VecEnv:
    """``venv`` wrapped like ``wrapper`` wraps its own ``VecEnv``, for evaluation (wrappers that keep the
    observations, e.g. ``VecMonitor``, are not mirrored)."""
    if isinstance(wrapper, VecNormalize):
        # frozen statistics (synced from training before each evaluation) and the raw reward
        mirrored = VecNormalize(
            venv,
            training=False,
            norm_obs=wrapper.norm_obs,
            norm_reward=False,
            norm_obs_keys=wrapper.norm_obs_keys,
            clip_obs=wrapper.clip_obs,
            clip_reward=wrapper.clip_reward,
            gamma=wrapper.gamma,
            epsilon=wrapper.epsilon,
        )
        sync_normalization(wrapper, mirrored)
        return mirrored
    if isinstance(wrapper, VecFrameStack):
        return VecFrameStack(venv, wrapper.stacked_obs.n_stack, channels_order=_channels_order(wrapper.stacked_obs))  # type: ignore[arg-type]
    if isinstance(wrapper, VecTransposeImage):
        return VecTransposeImage(venv, skip=wrapper.skip)
    if isinstance(wrapper, VecExtractDictObs):
        return VecExtractDictObs(venv, wrapper.key)
    return venv


def make_eval_env_like(training_env: VecEnv, seed: int | None = None, eval_max_episode_steps: int | None = None) -> VecEnv:
    """
    A one-env eval ``VecEnv`` built like ``training_env``, for callbacks that must work from a bare zoo yml entry
    (the zoo constructs them before any env exists). The gym env is re-made from the first sub-env's spec with its
    recorded wrappers, or copied from a ``DummyVecEnv`` where a wrapper's arguments are unknown; then a ``Monitor``,
    a ``DummyVecEnv``, and the training env's vec wrappers that change observations, mirrored (``VecNormalize``
    frozen, without reward normalization: sync its statistics before each evaluation with
    :func:`sync_normalization`). The details, and when it refuses: docs/algorithms/callbacks.md. Where the env has no
    time limit of its own, an episode stops after ``eval_max_episode_steps`` steps (:mod:`sb3_course.common.eval_bound`).

    :param training_env: the training env (``model.get_env()``)
    :param seed: seed of the eval env's first reset (None: not seeded)
    :param eval_max_episode_steps: the bound; None: 10_000, or the launcher's ``--eval-max-episode-steps``
    :return: the eval env
    """
    # beneath the Monitor (of a copied env), which then sees the cut episode end
    env = bound_eval_env(_make_single_env(training_env), eval_max_episode_steps)
    if not is_wrapped(env, Monitor):
        env = Monitor(env)
    eval_env: VecEnv = DummyVecEnv([lambda: env])
    for wrapper in reversed(_vec_wrappers(training_env)):
        eval_env = _mirror(wrapper, eval_env)
    for kind in ("observation_space", "action_space"):
        if getattr(eval_env, kind) != getattr(training_env, kind):
            eval_env.close()
            found, expected = getattr(eval_env, kind), getattr(training_env, kind)
            raise ValueError(
                f"The eval env built like the training env has the {kind.replace('_', ' ')} {found}, the training env "
                f"{expected}; {ASK_FOR_EVAL_ENV}"
            )
    if seed is not None:
        eval_env.seed(seed)
    return eval_env


def sync_normalization(training_env: VecEnv, eval_env: VecEnv) -> None:
    """
    Copy the observation and return statistics of the training env's ``VecNormalize`` into the eval env's, as SB3's
    ``sync_envs_normalization`` does, but without requiring both wrapper chains to be identical (the eval env built by
    :func:`make_eval_env_like` skips the wrappers that keep the observations).
    """
    training, evaluation = unwrap_vec_normalize(training_env), unwrap_vec_normalize(eval_env)
    if training is None or evaluation is None:
        return
    if hasattr(training, "obs_rms"):
        evaluation.obs_rms = copy.deepcopy(training.obs_rms)
    evaluation.ret_rms = copy.deepcopy(training.ret_rms)
