"""The optimizer in its fused form where torch has one: one kernel per step for all parameters, not one per tensor."""

import inspect
from typing import Any

import torch as th


def fused_by_default(optimizer_class: type[th.optim.Optimizer], kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """
    :param optimizer_class: the optimizer
    :param kwargs: its keyword arguments, as the user gave them
    :return: ``kwargs`` with ``fused=True`` when the optimizer takes it and neither ``fused`` nor ``foreach`` was given
        (Adam's single-tensor loop was a tenth of FQI's run time: docs/benchmarks.md, "One batched pass")
    """
    kwargs = {} if kwargs is None else dict(kwargs)
    if "fused" in inspect.signature(optimizer_class).parameters and not {"fused", "foreach"} & set(kwargs):
        kwargs["fused"] = True
    return kwargs
