"""
The tabular methods' schedules and epsilon-greedy draws, planned many steps ahead in a few array operations (the
per-step path of ``TabularAlgorithm`` is a few microseconds: docs/benchmarks.md, tabular throughput).
"""

from collections.abc import Iterator
from typing import Any

import numpy as np

# steps planned at once by plan_steps
PLAN_STEPS = 256

# (progress remaining, epsilon, alpha, this step's exploration draws: (coins, random actions) of the n_envs envs)
PlannedStep = tuple[float, float, float, tuple[np.ndarray, np.ndarray]]


def uniform_actions(uniform: np.ndarray, n_actions: int) -> np.ndarray:
    """:return: the uniformly random actions (table indices) that draws ``u ~ U[0, 1)`` stand for"""
    # (rounding could reach n_actions when u is just below 1)
    return np.minimum((uniform * n_actions).astype(np.int64), n_actions - 1)


def plan_steps(model: Any, n_steps: int) -> Iterator[PlannedStep]:
    """
    The schedules and the epsilon-greedy draws of the next ``n_steps`` steps, in a few array operations.
    Step ``k`` is the one that starts at ``num_timesteps + k * n_envs``: its progress remaining, epsilon and alpha
    are exactly those of SB3's per-step ``_update_current_progress_remaining`` and the schedules.

    :param model: the ``TabularAlgorithm``, at the start of the first planned step
    :param n_steps: number of steps to plan
    :return: an iterator over the planned steps
    """
    n_envs = model.n_envs
    starts = model.num_timesteps + n_envs * np.arange(n_steps)
    progress_remaining: list[float] = (1.0 - starts / model._total_timesteps).tolist()
    epsilons = [float(model.exploration_schedule(p)) for p in progress_remaining]
    alphas = [float(model.lr_schedule(p)) for p in progress_remaining]
    # one draw for the coin and one for the random action of every env at every step
    uniform = np.random.random((n_steps, 2, n_envs))
    explore = uniform[:, 0] < np.array(epsilons)[:, None]
    exploration = zip(explore, uniform_actions(uniform[:, 1], model._n_actions), strict=True)
    return zip(progress_remaining, epsilons, alphas, exploration, strict=True)
