"""Epsilon-greedy exploration, once for all algorithms."""

from collections.abc import Callable

import numpy as np


def epsilon_greedy(
    greedy_actions: np.ndarray, explore: np.ndarray, random_actions: np.ndarray | Callable[[int], np.ndarray]
) -> np.ndarray:
    """
    Each greedy action replaced by a uniformly random one where ``explore`` (drawn by the caller with probability
    epsilon: each algorithm keeps its own order of random draws, so seeded runs stay reproducible).

    :param greedy_actions: ``argmax_a Q(s_i, a)``, one row per observation
    :param explore: booleans, one per observation
    :param random_actions: the random actions, one row per observation, or a function that draws ``n`` of them
        (called only when some observation explores)
    :return: a new array of actions
    """
    actions = np.array(greedy_actions)
    if not np.any(explore):
        return actions
    if callable(random_actions):
        indices = np.flatnonzero(explore)
        actions[indices] = random_actions(len(indices))
        return actions
    return np.where(np.reshape(explore, (-1,) + (1,) * (actions.ndim - 1)), random_actions, actions).astype(actions.dtype)
