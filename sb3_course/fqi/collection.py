"""
How FQI collects its dataset: epsilon-greedy on its own iterate, uniformly random, or epsilon-greedy on another
model, given or saved (see docs/algorithms/fqi.md); and the files a saved FQI names, which a loaded one does not open.
"""

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy

from sb3_course.common import finite
from sb3_course.common.checks import require, require_train_freq
from sb3_course.common.exploration import epsilon_greedy
from sb3_course.common.models import load_collection_model, split_model_spec
from sb3_course.common.obs import Observation, first_array
from sb3_course.common.transitions import Transitions
from sb3_course.offline.datasets import check_dataset, load_dataset

COLLECTION_POLICIES = ("epsilon_greedy", "random")
# what a saved FQI names on disk (a dataset path or Minari id, a collection model's zip): a zip from a stranger could
# point anywhere, so a loaded model opens them only if the caller gives them again
FILE_FIELDS = ("dataset", "collection_policy")


def is_collection_policy(policy: Any) -> bool:
    """Whether ``policy`` is one of ``COLLECTION_POLICIES``, a SB3 model, or the path of a saved one."""
    saved = isinstance(policy, (str, Path)) and split_model_spec(policy)[1].is_file()
    return policy in COLLECTION_POLICIES or isinstance(policy, BaseAlgorithm) or saved


def check_arguments(model: Any) -> None:
    """
    :raises ValueError: for a bad ``train_freq``, ``collection_policy``, ``action_noise``, ``dataset`` or
        ``replay_buffer_class`` of FQI ``model``
    """
    require_train_freq(model, "train_freq")
    accepted = f"one of {COLLECTION_POLICIES}, a SB3 model, or the path of a saved one ('ALGO:PATH' or 'PATH')"
    require(model, is_collection_policy(model.collection_policy), "collection_policy", accepted)
    noise = model.action_noise
    require(model, noise is None or isinstance(noise, ActionNoise), "action_noise", "None or a SB3 ActionNoise")
    check_dataset(model.dataset, allow_none=True)
    buffer_class = model.replay_buffer_class
    valid_class = buffer_class is None or (isinstance(buffer_class, type) and issubclass(buffer_class, ReplayBuffer))
    require(model, valid_class, "replay_buffer_class", "None or a subclass of SB3's ReplayBuffer")


def load_collector(spec: str | Path, device: th.device | str, trust: bool = False) -> BaseAlgorithm:
    """
    :param spec: ``"ALGO:PATH"`` or ``"PATH"`` of a saved model (see :func:`~sb3_course.common.models.load_collection_model`)
    :param device: device to load it on
    :param trust: un-pickle the zip (FQI's ``allow_pickle``); by default it is loaded with ``safe_load``
    :return: the model, to act with
    """
    path = split_model_spec(spec)[1]
    if not path.is_file():
        raise ValueError(f"No saved model {str(path)!r}: collection_policy must be one of {COLLECTION_POLICIES}, "
                         "a model, or the path of a saved model ('ALGO:PATH' or 'PATH')")  # fmt: skip
    return load_collection_model(spec, device, trust)


def collector(model: Any) -> BaseAlgorithm:
    """:return: the model whose greedy actions FQI ``model`` collects: itself, or the collection model (loaded once)"""
    if isinstance(model.collection_policy, BaseAlgorithm):
        return model.collection_policy
    if model.collection_policy in COLLECTION_POLICIES:
        return model
    if model._collection_model is None:
        require_given(model, "collection_policy")
        model._collection_model = load_collector(model.collection_policy, model.device, model.allow_pickle)
    return model._collection_model


def collection_actions(
    model: Any, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """FQI's ``_sample_action``: the actions to step the envs with, and to store (``Box``: scaled to [-1, 1])."""
    if model.num_timesteps == model._num_timesteps_at_start:  # the first step of learn(): the env was just reset
        finite.check_observation(model._last_obs, "reset observation", f"num_timesteps={model.num_timesteps}")
    if model.collection_policy == "random" or model.num_timesteps < learning_starts:
        action = np.array([model.action_space.sample() for _ in range(n_envs)])
    else:
        assert model._last_obs is not None, "self._last_obs was not set"
        action = noisy_epsilon_greedy(collector(model), model._last_obs, model.exploration_rate, model.policy, action_noise)
    if isinstance(model.action_space, spaces.Box):
        # SB3's off-policy buffers store Box actions scaled to [-1, 1]
        return action, model.policy.scale_action(action)
    return action, action


def files_named_in_zip(model: Any, given: Mapping[str, Any]) -> set[str]:
    """:return: the ``FILE_FIELDS`` of a just-loaded FQI that name a file read from its zip, not ``given`` by the caller"""
    named = {name: getattr(model, name, None) for name in FILE_FIELDS if name not in given}
    return {name for name, value in named.items() if isinstance(value, (str, Path)) and value not in COLLECTION_POLICIES}


def load_offline_dataset(model: Any) -> ReplayBuffer:
    """:return: the offline dataset of FQI ``model``, read (unless only the zip it was loaded from names it)"""
    require_given(model, "dataset")
    buffer = load_dataset(model.dataset, model.observation_space, model.action_space, model.device, model.allow_pickle)
    Transitions.from_replay_buffer(buffer).check_finite()  # a NaN / inf in the dataset stops training before any fit
    return buffer


def require_given(model: Any, name: str) -> None:
    """:raises ValueError: when the field ``name`` of a loaded FQI names a file that only its zip gave"""
    if name in model._files_named_in_zip:
        value = str(getattr(model, name))
        trust = ", allow_pickle=True" if value.endswith(".pkl") else ""
        raise ValueError(
            f"This model was loaded from a zip that names the {name} {value!r}; a loaded model opens no file named "
            f"inside its zip: if you trust it, give it again: FQI.load(path, {name}={value!r}{trust})"
        )


def noisy_epsilon_greedy(
    actor: BaseAlgorithm,
    observation: Observation,
    epsilon: float,
    policy: BasePolicy,
    action_noise: ActionNoise | None = None,
) -> np.ndarray:
    """
    The greedy actions of ``actor`` (plus ``action_noise`` for Box actions), each replaced by a uniformly random one
    with probability ``epsilon``. The random draws, in this order: one coin per env, the noise, the greedy actions
    (not computed when every env explores: CEM would draw), one random action per exploring env.

    :param actor: the model whose greedy actions are collected (FQI itself, or the collection model)
    :param observation: the observations of the vec env, one row per env
    :param epsilon: probability of a uniformly random action
    :param policy: FQI's policy: its action space, and the scaled space of the noise
    :param action_noise: Box actions only: added in the scaled space, clipped to its bounds, as SB3's TD3 does
    :return: the actions, in the env's bounds
    """
    n_envs = len(first_array(observation))
    explore = np.random.rand(n_envs) < epsilon
    noise = action_noise() if action_noise is not None else None  # drawn every step: OU noise is a process
    if explore.all():  # no greedy action is needed
        return np.array([policy.action_space.sample() for _ in range(n_envs)])
    if actor.policy is policy:
        # FQI's own greedy action: its CEM search draws from the global generator, as the targets' does
        # (predict(deterministic=True) would search with the same fixed seed at every step)
        actions, _ = policy.predict(observation, deterministic=False)
    else:
        actions, _ = actor.predict(observation, deterministic=True)
    if noise is not None:
        actions = policy.unscale_action(np.clip(policy.scale_action(actions) + noise, -1.0, 1.0))
    return epsilon_greedy(actions, explore, lambda n: np.array([policy.action_space.sample() for _ in range(n)]))
