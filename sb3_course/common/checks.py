"""Checks of hyperparameters, with errors that name the bad value and what is accepted."""

import numpy as np


def require(model: object, condition: bool, name: str, accepted: str) -> None:
    """
    :param model: the algorithm, holding the hyperparameter as an attribute
    :param condition: whether the value is valid
    :param name: the hyperparameter's name
    :param accepted: what is accepted, e.g. ``"an integer >= 1"``
    :raises ValueError: naming the hyperparameter, its value and what is accepted, unless ``condition`` holds
    """
    if not condition:
        raise ValueError(f"Invalid {name}={getattr(model, name)!r}: expected {accepted}")


def is_integer(value: object) -> bool:
    """Whether ``value`` is an integer: a Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_positive_int(value: object) -> bool:
    """Whether ``value`` is an integer >= 1 (see :func:`is_integer`)."""
    return is_integer(value) and bool(value >= 1)  # type: ignore[operator]


def require_positive_int(model: object, name: str) -> None:
    """:raises ValueError: unless the hyperparameter ``name`` of ``model`` is an integer >= 1 (see :func:`require`)"""
    require(model, is_positive_int(getattr(model, name)), name, "an integer >= 1")
