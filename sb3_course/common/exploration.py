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
    greedy_actions = np.asarray(greedy_actions)
    if callable(random_actions):
        actions = greedy_actions.copy()
        indices = np.flatnonzero(explore)
        if len(indices):
            actions[indices] = random_actions(len(indices))
        return actions
    explore = np.asarray(explore)
    if explore.ndim != greedy_actions.ndim:
        # one coin per row: broadcast it over the action's own axes
        explore = explore.reshape(greedy_actions.shape[:1] + (1,) * (greedy_actions.ndim - 1))
    # (no np.any shortcut: the tabular methods call this at every step, where each numpy call counts)
    return np.where(explore, random_actions, greedy_actions).astype(greedy_actions.dtype, copy=False)
