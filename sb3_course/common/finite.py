"""
The first NaN or inf in an observation, a reward, a target or a loss stops training with a :class:`NonFiniteError`
that says where it came from: which value, which env of the ``VecEnv`` (or which transition of a dataset), which
step. SB3 checks only inside a ``VecCheckNan`` wrapper, and without one a NaN spreads silently until every parameter
is NaN. The checks are cheap (docs/benchmarks.md, "Non-finite checks: overhead"): one vectorised test per array and
step, tensors once per iteration, and the exact location is searched only once a check has failed.
"""

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

from sb3_course.common.obs import Observation, add_batch_dim

#: whether the checks run: ``benchmarks/finite_overhead.py`` turns them off to measure what they cost
ENABLED = True

HINT = "wrap the env in VecCheckNan(raise_exception=True) to see the action that led to it"


class NonFiniteError(ValueError):
    """A NaN or inf in an observation, a reward, a target or a loss: training stopped where it first appeared."""


def _env(row: int) -> str:
    return f"env {row}"


def _constant(where: str) -> Callable[[int], str]:
    return lambda _row: where


def check_array(values: np.ndarray, what: str, when: str, locate: Callable[[int], str] = _env, hint: str = HINT) -> None:
    """
    :param values: an array (at least 1-D) whose first axis is the env of a ``VecEnv`` (or the transition, the step of a batch)
    :param what: what the values are, e.g. ``"reward"``
    :param when: when they came, e.g. ``"num_timesteps=12"``
    :param locate: the first index of a value -> where it came from (default: ``"env {index}"``)
    :param hint: what to do about it, at the end of the message
    :raises NonFiniteError: at the first NaN / inf of ``values``
    """
    if not ENABLED or values.dtype.kind != "f":
        return
    # the sum of squares is NaN / inf where a value is: faster than np.isfinite(values).all() on the small arrays of
    # a step (docs/benchmarks.md, "Non-finite checks"); where it overflows (|x| > 1e19 in float32), the exact test decides
    if math.isfinite(np.vdot(values, values)) or np.isfinite(values).all():
        return
    rows = values.reshape(len(values), -1)
    row, entry = (int(i) for i in np.argwhere(~np.isfinite(rows))[0])
    inside = f" (entry {entry})" if rows.shape[1] > 1 else ""
    raise NonFiniteError(
        f"Non-finite {what}: {float(rows[row, entry])!r} from {locate(row)}{inside} at {when}; training stopped: {hint}"
    )


def check_observation(obs: Observation, what: str, when: str, locate: Callable[[int], str] = _env, hint: str = HINT) -> None:
    """:func:`check_array` of an observation batch (each key of a ``Dict`` one; integer observations are skipped)"""
    if isinstance(obs, dict):
        for key, values in obs.items():
            check_observation(values, f"{what}[{key!r}]", when, locate, hint)
    else:
        check_array(np.asarray(obs), what, when, locate, hint)


def check_step(new_obs: Any, rewards: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]], num_timesteps: int) -> None:
    """
    The checks of one ``VecEnv`` step, before anything uses it.

    :param new_obs: the observations it returned (a reset one in the envs whose episode ended)
    :param rewards: the rewards
    :param dones: the envs whose episode ended: their final observation (in ``infos``) is checked too
    :param infos: the infos, with ``terminal_observation``
    :param num_timesteps: the model's ``num_timesteps``, this step counted
    :raises NonFiniteError: at the first NaN / inf
    """
    when = f"num_timesteps={num_timesteps}"
    check_observation(new_obs, "observation", when)
    check_array(rewards, "reward", when)
    for env_idx in dones.nonzero()[0].tolist():
        if infos[env_idx].get("terminal_observation") is not None:
            final_obs = add_batch_dim(infos[env_idx]["terminal_observation"])
            check_observation(final_obs, "final observation", when, _constant(_env(env_idx)))


def check_value(value: float, what: str, when: str, hint: str = "the model diverged") -> None:
    """:raises NonFiniteError: if ``value`` (a loss already on the CPU, e.g. for the logs) is NaN or inf"""
    if ENABLED and not np.isfinite(value):
        raise NonFiniteError(f"Non-finite {what}: {value!r} at {when}; training stopped: {hint}")


def check_tensor(values: th.Tensor, what: str, when: str, locate: Callable[[int], str], hint: str) -> None:
    """:func:`check_array` of a tensor, one device sync (call it once per iteration, not per gradient step)"""
    if ENABLED and not bool(th.isfinite(values).all()):
        check_array(values.detach().cpu().numpy(), what, when, locate, hint)


def transition(index: int) -> str:
    """:return: where a value of a dataset's flat arrays came from"""
    return f"transition {index} of the dataset"


def _next_entry(next_state: int, env_idx: int) -> Callable[[int], str]:
    return lambda action: f"Q(s'={next_state}, a={action}) of env {env_idx}"


def check_td_update(
    squared_td_errors: float,
    q_table: np.ndarray,
    states: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_states: np.ndarray,
    td_errors: np.ndarray,
    num_timesteps: int,
) -> None:
    """
    The tabular TD update's check: the sum of its squared TD errors, already computed for the logs, is non-finite
    when a reward or a Q-table entry it reads is (or when the update would overflow). Checked before the update, so
    the table stays as it was.

    :param squared_td_errors: the sum of the squared TD errors of the step
    :param q_table: the table, ``(n_states, n_actions)``
    :param states: table indices of ``s``
    :param actions: table indices of ``a``
    :param rewards: ``r``
    :param next_states: table indices of ``s'``
    :param td_errors: the TD errors
    :param num_timesteps: the model's ``num_timesteps``, this step counted
    :raises NonFiniteError: naming the reward, the Q-table entry or the TD error, and the env
    """
    if not ENABLED or np.isfinite(squared_td_errors):
        return
    when = f"num_timesteps={num_timesteps}"
    check_array(rewards, "reward", when)
    hint = "the table was left as it was before this update"
    q_sa = q_table[states, actions]
    check_array(q_sa, "Q-table entry Q(s, a)", when, lambda i: f"Q(s={states[i]}, a={actions[i]}) of env {i}", hint)
    for i, row in enumerate(q_table[next_states]):
        check_array(row, "Q-table entry Q(s', .)", when, _next_entry(int(next_states[i]), i), hint)
    check_array(td_errors, "TD error", when, hint="its square overflows: the values diverged (lower learning_rate?)")
    raise NonFiniteError(f"Non-finite squared TD error at {when}: the values diverged; {hint}")
