"""
Gymnasium wrappers for the lectures' problems, usable from a zoo yml (``env_wrapper: sb3_course.wrappers.X``).

Both record their constructor arguments (``gym.utils.RecordConstructorArgs``), so ``gym.make(wrapped_env.spec)``
re-creates the wrapped env.
"""

import itertools
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_course.common.checks import is_integer
from sb3_course.common.spaces import UnsupportedSpaceError

__all__ = ["DiscretizeAction", "OneHotObservation"]


def _env_name(env: gym.Env) -> str:
    return env.spec.id if env.spec is not None else str(env)


class OneHotObservation(gym.ObservationWrapper[np.ndarray, Any, Any], gym.utils.RecordConstructorArgs):
    """
    ``Discrete(n)`` observation ``s`` -> the one-hot vector ``e_s``, a float32 ``Box(0, 1, (n,))``, so that
    function approximators (REINFORCE, FQI, stock DQN / PPO) run on the toy-text envs; a linear function of ``e_s``
    is a table (``w . e_s = w[s]``), the setting where tabular results carry over exactly.

    (gymnasium's ``FlattenObservation`` also one-hot encodes a ``Discrete`` space, but as an int64 Box.)

    :param env: an env with a ``Discrete`` observation space (``start`` other than 0 allowed)
    """

    def __init__(self, env: gym.Env):
        space = env.observation_space
        if not isinstance(space, spaces.Discrete):
            raise UnsupportedSpaceError(
                f"OneHotObservation needs a Discrete observation space, got {space} (env {_env_name(env)})"
            )
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self._start = int(space.start)
        self._eye = np.eye(int(space.n), dtype=np.float32)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(int(space.n),), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        # a fresh array per step: callers may keep or modify it
        return self._eye[int(observation) - self._start].copy()


class DiscretizeAction(gym.ActionWrapper[Any, Any, np.ndarray], gym.utils.RecordConstructorArgs):
    """
    ``Box`` actions -> ``Discrete(n)``: action ``i`` is the point ``actions[i]`` of the Box, so that the algorithms
    of discrete actions (stock DQN, FQI's ``FQIPolicy``) run on Pendulum-v1 or MountainCarContinuous-v0.

    The points are either a grid, ``n_bins[d]`` evenly spaced values from ``low[d]`` to ``high[d]`` (both included:
    bang-bang optima of torque-limited tasks lie on the bounds) in every dimension ``d`` and all their combinations
    (``Discrete(prod(n_bins))``, the first dimension varying slowest, as ``itertools.product``), or the given
    ``actions``. E.g. Pendulum-v1 with ``n_bins=5``: torques ``[-2, -1, 0, 1, 2]``.
    (gymnasium's own ``DiscretizeAction`` takes bin *centres*, which never reach the bounds.)

    :param env: an env with a ``Box`` action space
    :param n_bins: values per dimension of the grid: an integer >= 2, or one per dimension of the flattened Box
        (default 5 per dimension when ``actions`` is not given; the grid needs finite bounds)
    :param actions: the points of the Box to choose from instead of a grid, at least 2, distinct, each of the
        Box's shape (for a Box of shape ``(1,)``, plain numbers are accepted too) and within its bounds
    """

    def __init__(
        self,
        env: gym.Env,
        n_bins: int | Sequence[int] | None = None,
        actions: Sequence[Any] | np.ndarray | None = None,
    ):
        box = env.action_space
        if not isinstance(box, spaces.Box):
            raise UnsupportedSpaceError(f"DiscretizeAction needs a Box action space, got {box} (env {_env_name(env)})")
        if n_bins is not None and actions is not None:
            raise ValueError(f"Give either n_bins or actions to DiscretizeAction, not both (n_bins={n_bins!r})")
        points = self._grid(box, 5 if n_bins is None else n_bins) if actions is None else self._check_actions(box, actions)
        # recorded as plain numbers and lists, not numpy values: the spec stays JSON
        recorded_bins = None if n_bins is None else int(n_bins) if is_integer(n_bins) else [int(n) for n in n_bins]  # type: ignore[arg-type, union-attr]
        recorded_actions = None if actions is None else np.asarray(actions, dtype=np.float64).tolist()
        gym.utils.RecordConstructorArgs.__init__(self, n_bins=recorded_bins, actions=recorded_actions)
        gym.ActionWrapper.__init__(self, env)
        #: the points of the Box, ``actions[i]`` being action ``i``: shape ``(n, *box.shape)``
        self.actions: np.ndarray = points.astype(box.dtype)
        self.actions.setflags(write=False)
        self.action_space = spaces.Discrete(len(self.actions))

    @staticmethod
    def _grid(box: spaces.Box, n_bins: int | Sequence[int]) -> np.ndarray:
        low, high = box.low.flatten().astype(np.float64), box.high.flatten().astype(np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise UnsupportedSpaceError(f"DiscretizeAction's grid needs finite bounds, got {box}: give the points in actions")
        if not np.issubdtype(box.dtype, np.floating):
            raise UnsupportedSpaceError(
                f"DiscretizeAction's grid needs a floating-point Box, got {box}: give the points in actions"
            )
        n_dims = low.size
        per_dim: list[Any]
        if is_integer(n_bins):
            per_dim = [n_bins] * n_dims
        elif isinstance(n_bins, (Sequence, np.ndarray)) and not isinstance(n_bins, str):
            per_dim = list(n_bins)
        else:
            per_dim = []
        if len(per_dim) != n_dims or not all(is_integer(n) and n >= 2 for n in per_dim):
            raise ValueError(
                f"Invalid n_bins={n_bins!r}: expected an integer >= 2, or a list of integers >= 2 with one per dimension "
                f"of {box} ({n_dims}); a grid includes both bounds"
            )
        values = [np.linspace(low[d], high[d], int(per_dim[d])) for d in range(n_dims)]
        return np.array(list(itertools.product(*values))).reshape(-1, *box.shape)

    @staticmethod
    def _check_actions(box: spaces.Box, actions: Sequence[Any] | np.ndarray) -> np.ndarray:
        try:
            points = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError) as error:  # not numbers, or ragged lists
            raise ValueError(f"Invalid actions={actions!r}: expected a list of points of {box}") from error
        if points.ndim == 1 and box.shape == (1,):
            points = points.reshape(-1, 1)
        if points.ndim == 0 or points.shape[1:] != box.shape or len(points) < 2:
            raise ValueError(
                f"Invalid actions={actions!r}: expected a list of at least 2 points of shape {box.shape} (those of {box}), "
                f"got an array of shape {points.shape}"
            )
        outside = ~np.isfinite(points) | (points < box.low) | (points > box.high)
        if np.any(outside):
            bad = [points[i].tolist() for i in sorted(set(np.nonzero(outside)[0]))]
            raise ValueError(f"Invalid actions: the points {bad} are not within the bounds of {box}")
        if len(np.unique(points.reshape(len(points), -1), axis=0)) < len(points):
            raise ValueError(f"Invalid actions={actions!r}: the points must be distinct")
        return points

    def action(self, action: Any) -> np.ndarray:
        """
        :param action: the index ``i`` of an action, in ``0 .. n - 1`` (an int or an array of one element)
        :return: the point ``actions[i]`` of the wrapped env's Box (a fresh array)
        """
        index: Any = np.asarray(action).item() if np.size(action) == 1 else None
        if not is_integer(index) or not 0 <= index < len(self.actions):
            raise ValueError(f"Invalid action {action!r}: expected an integer in [0, {len(self.actions)})")
        return self.actions[index].copy()
