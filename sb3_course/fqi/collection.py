"""
The collection policies FQI can fill its dataset with: epsilon-greedy on its own iterate, uniformly random, or
epsilon-greedy on another model, given or saved (see docs/algorithms/fqi.md). ``FQI._sample_action`` picks among them.
"""

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy

from sb3_course.common.exploration import epsilon_greedy
from sb3_course.common.models import load_collection_model, split_model_spec
from sb3_course.common.obs import Observation, first_array

COLLECTION_POLICIES = ("epsilon_greedy", "random")


def is_collection_policy(policy: Any) -> bool:
    """Whether ``policy`` is one of ``COLLECTION_POLICIES``, a SB3 model, or the path of a saved one."""
    saved = isinstance(policy, (str, Path)) and split_model_spec(policy)[1].is_file()
    return policy in COLLECTION_POLICIES or isinstance(policy, BaseAlgorithm) or saved


def load_collector(spec: str | Path, device: th.device | str, trust: bool = False) -> BaseAlgorithm:
    """
    :param spec: ``"ALGO:PATH"`` or ``"PATH"`` of a saved model (see :func:`~sb3_course.common.models.load_collection_model`)
    :param device: device to load it on
    :param trust: un-pickle the zip (FQI's ``allow_pickle``); by default it is loaded with ``safe_load``
    :return: the model, to act with
    """
    path = split_model_spec(spec)[1]
    if not path.is_file():
        raise ValueError(
            f"No saved model {str(path)!r}: collection_policy must be one of {COLLECTION_POLICIES}, "
            "a model, or the path of a saved model ('ALGO:PATH' or 'PATH')"
        )
    return load_collection_model(spec, device, trust)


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
