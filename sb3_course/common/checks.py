"""
Checks of hyperparameters, with errors that name the bad value and what is accepted.

Each ``require_*`` checks the type first (a string ``"0.99"``, a bool or a float where an integer is expected never
reaches a comparison), then the range, and raises a ``ValueError`` (one ``except`` catches every bad input) before
any training step, so an algorithm's ``_check_hyperparameters`` stays a short list of declarations.
"""

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

# what the checks read a hyperparameter from: the object holding it as an attribute, or a mapping (keyword arguments)
Owner = object | Mapping[str, Any]


def _value(owner: Owner, name: str) -> Any:
    return owner[name] if isinstance(owner, Mapping) else getattr(owner, name)


def require(owner: Owner, condition: bool, name: str, accepted: str) -> None:
    """
    :param owner: the object holding the hyperparameter as an attribute (the algorithm), or a mapping
    :param condition: whether the value is valid
    :param name: the hyperparameter's name
    :param accepted: what is accepted, e.g. ``"an integer >= 1"``
    :raises ValueError: naming the hyperparameter, its value and what is accepted, unless ``condition`` holds
    """
    if not condition:
        raise ValueError(f"Invalid {name}={_value(owner, name)!r}: expected {accepted}")


def is_integer(value: object) -> bool:
    """Whether ``value`` is an integer: a Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """Whether ``value`` is a real number: a Python or numpy integer or float, not a bool (nor a string)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def is_positive_int(value: object) -> bool:
    """Whether ``value`` is an integer >= 1 (see :func:`is_integer`)."""
    return is_integer(value) and bool(value >= 1)  # type: ignore[operator]


def _number(bound: float) -> str:
    return f"{bound:g}" if isinstance(bound, float) else str(bound)


def _interval(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    """:return: ``"in [0, 1)"``, ``"> 0"``, ``">= 1"``, ... (empty without bounds)"""
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{_number(low)}, {_number(high)}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {_number(low)}"
    if high is not None:
        return f"{'<' if high_open else '<='} {_number(high)}"
    return ""


def _within(value: Any, low: float | None, high: float | None, low_open: bool, high_open: bool) -> bool:
    above = low is None or (value > low if low_open else value >= low)
    below = high is None or (value < high if high_open else value <= high)
    return bool(above and below)


def _accepted(what: str, allow_none: bool, also: str | None = None) -> str:
    """``what``, after ``None`` and before ``also`` when they are accepted too."""
    options = [*(["None"] if allow_none else []), what, *([also] if also else [])]
    return options[0] if len(options) == 1 else f"{', '.join(options[:-1])} or {options[-1]}"


def require_float(
    owner: Owner,
    name: str,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    allow_none: bool = False,
    allow_inf: bool = False,
    noun: str = "float",
) -> None:
    """
    :param owner: the object (or mapping) holding the hyperparameter ``name``
    :param low: the lowest value accepted (None: no bound)
    :param high: the highest value accepted (None: no bound)
    :param low_open: ``low`` itself is excluded
    :param high_open: ``high`` itself is excluded
    :param allow_none: None is accepted too
    :param allow_inf: ``+inf`` is accepted too (e.g. "no clipping"); NaN never is
    :param noun: what the value is, in the message (``"float"``, ``"probability"``, ...)
    :raises ValueError: unless the value is a finite real number (an int is one, a bool is not) within the bounds
    """
    value = _value(owner, name)
    interval = _interval(low, high, low_open, high_open)
    # an interval bounded on both sides says it is finite; otherwise the message says so (inf > 0 holds)
    finite = "" if (low is not None and high is not None) or allow_inf else "finite "
    what = f"a {finite}{noun} {interval}".strip()
    valid = value is None and allow_none
    if is_real(value) and not math.isnan(value):
        valid = (math.isfinite(value) or (allow_inf and value > 0)) and _within(value, low, high, low_open, high_open)
    require(owner, valid, name, _accepted(what, allow_none, "inf" if allow_inf else None))


def require_int(owner: Owner, name: str, low: int | None = None, high: int | None = None, allow_none: bool = False) -> None:
    """
    :param owner: the object (or mapping) holding the hyperparameter ``name``
    :param low: the lowest value accepted (None: no bound)
    :param high: the highest value accepted (None: no bound)
    :param allow_none: None is accepted too
    :raises ValueError: unless the value is an integer (Python or numpy; not a bool, not a float such as ``2.0``)
        within the bounds
    """
    value = _value(owner, name)
    valid = (value is None and allow_none) or (is_integer(value) and _within(value, low, high, False, False))
    what = f"an integer {_interval(low, high, False, False)}".strip()
    require(owner, valid, name, _accepted(what, allow_none))


def require_bool(owner: Owner, name: str) -> None:
    """:raises ValueError: unless the value is a bool (the string ``"False"`` would be true)"""
    require(owner, isinstance(_value(owner, name), (bool, np.bool_)), name, "True or False")


def require_choice(owner: Owner, name: str, choices: Sequence[Any]) -> None:
    """:raises ValueError: unless the value is one of ``choices``, of its type (``True`` is not ``1``)"""
    value = _value(owner, name)
    valid = any(
        isinstance(value, type(choice)) and isinstance(value, bool) == isinstance(choice, bool) and value == choice
        for choice in choices
    )
    require(owner, valid, name, f"one of {tuple(choices)}")


def require_lr(owner: Owner, name: str, allow_none: bool = False) -> None:
    """:raises ValueError: unless the value is a schedule (a callable of the progress remaining) or a finite float > 0"""
    value = _value(owner, name)
    valid = (value is None and allow_none) or callable(value) or (is_real(value) and math.isfinite(value) and value > 0)
    require(owner, valid, name, _accepted("a finite float > 0", allow_none, "a schedule"))


def require_seed(owner: Owner, name: str = "seed") -> None:
    """:raises ValueError: unless the value is None or an integer numpy can seed with (``0 <= seed < 2**32``)"""
    require_int(owner, name, 0, 2**32 - 1, allow_none=True)


def require_train_freq(owner: Owner, name: str = "train_freq") -> None:
    """
    :raises ValueError: unless the value is SB3's ``train_freq``: an integer >= 1 (steps), or a tuple of one and its
        unit, ``"step"`` or ``"episode"`` (a Python ``int``: SB3's conversion refuses numpy integers)
    """
    value = _value(owner, name)
    frequency, unit = value if isinstance(value, tuple) and len(value) == 2 else (value, "step")
    valid_unit = isinstance(unit, TrainFrequencyUnit) or (isinstance(unit, str) and unit in ("step", "episode"))
    valid = isinstance(frequency, int) and not isinstance(frequency, bool) and frequency >= 1 and valid_unit
    require(owner, valid, name, "an integer >= 1 or a tuple (integer >= 1, 'step' or 'episode')")


def check_base_arguments(verbose: Any, stats_window_size: Any, policy_kwargs: Any, seed: Any, tensorboard_log: Any) -> None:
    """
    The arguments of SB3's ``BaseAlgorithm`` that every algorithm takes; called before ``super().__init__``, which
    compares ``verbose`` at once.

    :raises ValueError: for the first bad one
    """
    arguments = dict(verbose=verbose, stats_window_size=stats_window_size, policy_kwargs=policy_kwargs, seed=seed)
    require_int(arguments, "verbose", 0)
    require_int(arguments, "stats_window_size", 1)
    require(arguments, policy_kwargs is None or isinstance(policy_kwargs, dict), "policy_kwargs", "None or a dict")
    require_seed(arguments)
    valid_log = tensorboard_log is None or isinstance(tensorboard_log, (str, os.PathLike))
    require(dict(tensorboard_log=tensorboard_log), valid_log, "tensorboard_log", "None or a folder path")


#: what :func:`is_dataset_id` accepts, for messages
DATASET_ID = "a Minari dataset id '(namespace/)name-vN', e.g. 'cartpole/ppo-v0'"


def is_dataset_id(value: object) -> bool:
    """Whether ``value`` is a Minari dataset id with its version (Minari's own parser fails on ``"cartpole"``)."""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(value) if isinstance(value, str) else None
    return match is not None and match.group("version") is not None


def require_dataset_id(owner: Owner, name: str) -> None:
    """:raises ValueError: unless the value is a Minari dataset id with a version, ``(namespace/)name-vN``"""
    require(owner, is_dataset_id(_value(owner, name)), name, DATASET_ID)
