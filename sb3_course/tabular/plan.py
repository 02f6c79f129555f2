"""
The tabular methods' schedules and epsilon-greedy draws, planned many steps ahead in a few array operations (so that
a step of ``TabularAlgorithm`` is a few numpy calls: docs/benchmarks.md, "Tabular methods"), and the greedy action
with its ties broken at random.

The planned steps are plain tuples, unpacked into named variables where they are used: a ``NamedTuple`` built per
step measurably slows the step (docs/benchmarks.md, "The per-step tricks, one by one").
"""

from collections.abc import Iterator
from itertools import repeat
from typing import Any

import numpy as np

# steps planned at once by plan_steps
PLAN_STEPS = 256
# at most this many draws planned at once (8 MiB): fewer steps, by halves, for many envs and actions
MAX_PLANNED_DRAWS = 2**20


#: ``(flat, actions, row_starts)``: a uniformly random order of the actions in each row of a ``(batch, n_actions)``
#: array of action values: the flat indices of each row's entries in that order ``(batch, n_actions)``, the actions of
#: each row in that order laid flat ``(batch * n_actions,)``, the flat index of each row's first entry ``(batch,)``
RandomOrder = tuple[np.ndarray, np.ndarray, np.ndarray]
#: ``(explore, random_actions, order)`` of a batch of states: the coins, the random actions, the random orders of the
#: actions that break the greedy ties
Exploration = tuple[np.ndarray, np.ndarray, RandomOrder]
#: ``(progress_remaining, epsilon, alpha, exploration)``: the schedules of one step and its draws for the ``n_envs`` envs
PlannedStep = tuple[float, float, float, Exploration]


def uniform_actions(uniform: np.ndarray, n_actions: int) -> np.ndarray:
    """:return: the uniformly random actions (table indices) that draws ``u ~ U[0, 1)`` stand for"""
    # (rounding could reach n_actions when u is just below 1)
    return np.minimum((uniform * n_actions).astype(np.int64), n_actions - 1)


def greedy_actions(q_values: np.ndarray, order: RandomOrder) -> np.ndarray:
    """
    ``argmax_a Q(s, a)`` with ties broken uniformly at random (Sutton & Barto, section 2.2): the first best action
    in a uniformly random order of the actions. (With an all-zero table, the first best action in the actions' own
    order is action 0 in every state.)

    :param q_values: ``Q(s, .)``, ``(batch, n_actions)``
    :param order: a random order of the actions in each row
    :return: the greedy actions (table indices), ``(batch,)``
    """
    flat, actions, row_starts = order
    # each row in the random order, its first best entry, that entry's action (cheaper than one key per action or the
    # k-th maximiser picked by one draw: docs/benchmarks.md, "The per-step tricks, one by one")
    return actions[row_starts + q_values.ravel()[flat].argmax(axis=1)]


def exploration_draws(uniform: np.ndarray, epsilon: float | np.ndarray, n_actions: int) -> Iterator[Exploration]:
    """
    :param uniform: draws ``u ~ U[0, 1)``, ``(n_steps, batch, n_actions + 2)``: for each row of each step the coin,
        the random action, and the draws whose ``argsort`` is the random order of the actions
    :param epsilon: probability of a random action, a float or one per step (``(n_steps, 1)``)
    :param n_actions: number of actions
    :return: for each step, the coins (explore or not), the random actions and the random orders they stand for
    """
    n_steps, batch = uniform.shape[:2]
    orders = uniform[..., 2:].argsort(axis=-1)
    row_starts = n_actions * np.arange(batch)
    random_orders = zip(orders + row_starts[:, None], orders.reshape(n_steps, -1), repeat(row_starts))
    explore, random_actions = uniform[..., 0] < epsilon, uniform_actions(uniform[..., 1], n_actions)
    return zip(explore, random_actions, random_orders, strict=True)


def plan_steps(model: Any, n_steps: int) -> Iterator[PlannedStep]:
    """
    The schedules and the epsilon-greedy draws of the next ``n_steps`` steps (fewer, by halves, where they would be
    more than ``MAX_PLANNED_DRAWS`` draws), in a few array operations. Step ``k`` is the one that starts at
    ``num_timesteps + k * n_envs``: its progress remaining, epsilon and alpha are exactly those of SB3's per-step
    ``_update_current_progress_remaining`` and the schedules.

    :param model: the ``TabularAlgorithm``, at the start of the first planned step
    :param n_steps: number of steps to plan
    :return: an iterator over the planned steps
    """
    n_envs, n_actions = model.n_envs, model._n_actions
    while n_steps > 1 and n_steps * n_envs * (n_actions + 2) > MAX_PLANNED_DRAWS:
        n_steps //= 2
    starts = model.num_timesteps + n_envs * np.arange(n_steps)
    progress_remaining: list[float] = (1.0 - starts / model._total_timesteps).tolist()
    epsilons = [float(model.exploration_schedule(p)) for p in progress_remaining]
    alphas = [float(model.lr_schedule(p)) for p in progress_remaining]
    # for every env at every step: the coin, the random action, and the random order of the actions for the ties
    uniform = np.random.random((n_steps, n_envs, n_actions + 2))
    exploration = exploration_draws(uniform, np.array(epsilons)[:, None], n_actions)
    return zip(progress_remaining, epsilons, alphas, exploration, strict=True)
