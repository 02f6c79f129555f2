"""
The frozen-target pass of the fitted methods (FQI, FQE): the 1-step targets ``y_i = r_i + gamma (1 - terminated_i)
V(s'_i)`` of the current iterate, computed once for the whole dataset before each iteration's regression.
"""

from collections.abc import Callable

import torch as th

from sb3_course.common.obs import Observation, take
from sb3_course.common.transitions import Transitions

TensorObs = th.Tensor | dict[str, th.Tensor]


def frozen_targets(
    data: Transitions,
    next_value: Callable[[TensorObs, slice], th.Tensor],
    gamma: float,
    chunk_size: int,
    to_tensor: Callable[[Observation], TensorObs],
    device: th.device,
) -> th.Tensor:
    """
    The targets of the whole dataset, chunk by chunk under ``no_grad`` (the chunk size sets the speed: see
    docs/benchmarks.md, "Target pass and memory"). The caller puts its network in eval mode first.

    :param data: the dataset
    :param next_value: ``V(s'_i)`` of a chunk: its next observations (as tensors) and its rows of ``data``, e.g.
        ``max_a' Q(s'_i, a')`` (FQI) or ``E_{a' ~ pi(.|s'_i)} Q(s'_i, a')`` (FQE); shape (chunk,)
    :param gamma: discount factor
    :param chunk_size: transitions per chunk
    :param to_tensor: observations (numpy) -> tensors on ``device``, as the network sees them
    :param device: device of the targets
    :return: ``y_i`` for every transition of ``data``, shape (len(data),), on ``device``
    """
    targets = th.empty(len(data), device=device)
    with th.no_grad():
        for start in range(0, len(data), chunk_size):
            rows = slice(start, start + chunk_size)
            next_values = next_value(to_tensor(take(data.next_observations, rows)), rows)
            rewards = th.as_tensor(data.rewards[rows], device=device)
            not_terminal = 1.0 - th.as_tensor(data.terminated[rows], device=device)
            # 1-step target of the current iterate, frozen for the whole iteration
            targets[rows] = rewards + gamma * not_terminal * next_values
    return targets
