"""
Observations that may be arrays or dicts of arrays (``Dict`` spaces), and the end of an episode in a ``VecEnv``'s
infos: one helper each, so no algorithm or callback writes its own ``isinstance(obs, dict)`` or reads
``"TimeLimit.truncated"`` itself.
"""

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

Observation = np.ndarray | dict[str, np.ndarray]
T = TypeVar("T")


def map_obs(function: Callable[[Any], Any], obs: Any) -> Any:
    """
    :param function: applied to the array, or to each array of a dict
    :param obs: an array (or tensor) or a dict of them
    :return: the result, a dict with the same keys where ``obs`` is a dict
    """
    if isinstance(obs, dict):
        return {key: function(value) for key, value in obs.items()}
    return function(obs)


def take(obs: Any, index: Any) -> Any:
    """:return: ``obs[index]`` of an array or tensor, or of each entry of a dict (no copy where indexing gives a view)"""
    return map_obs(lambda value: value[index], obs)


def copy_obs(obs: Any) -> Observation:
    """:return: a numpy copy (vec envs may reuse their buffers between steps)"""
    return map_obs(np.array, obs)


def add_batch_dim(obs: Any) -> Observation:
    """:return: ``obs`` with a leading batch axis of size 1"""
    return map_obs(lambda value: np.asarray(value)[None], obs)


def join(items: Sequence[Any], function: Callable[[list[Any]], np.ndarray] = np.concatenate) -> Observation:
    """
    :param items: arrays, or dicts of arrays with the same keys
    :param function: how to join a list of arrays (``np.concatenate`` or ``np.stack``)
    :return: the joined array, or dict of joined arrays
    """
    if isinstance(items[0], dict):
        return {key: function([item[key] for item in items]) for key in items[0]}
    return function(list(items))


def first_array(obs: Any) -> Any:
    """:return: the array itself, or the first array of a dict (to read a batch size)"""
    return obs[next(iter(obs))] if isinstance(obs, dict) else obs


def row_bytes(obs: Observation) -> int:
    """:return: the bytes of one row (first-axis entry) of the observations"""
    return sum(value[0].nbytes for value in obs.values()) if isinstance(obs, dict) else obs[0].nbytes


# ---- the end of an episode ------------------------------------------------------------------------------------------


def is_truncated(info: dict[str, Any]) -> bool:
    """
    Whether a ``VecEnv`` step that ended an episode was a time-limit truncation, not a termination (SB3 sets
    ``info["TimeLimit.truncated"] = truncated and not terminated``). Truncation is not termination: bootstrap there.
    """
    return bool(info.get("TimeLimit.truncated", False))


def final_observation(info: dict[str, Any]) -> Any:
    """
    :param info: the info of a ``VecEnv`` step that ended an episode
    :return: ``s_T``, the observation after the last step (the ``VecEnv`` already returned the reset one)
    """
    if "terminal_observation" not in info:
        raise ValueError("An episode ended without 'terminal_observation' in its info: use a SB3 VecEnv")
    return info["terminal_observation"]
