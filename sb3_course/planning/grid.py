"""
Where the states of a grid env lie, read from the env itself, nothing known per env id: the grid from its ``desc``
(FrozenLake, any map), ``shape`` (CliffWalking) or ``size`` (GridWorld); the direction of each action from the
``UP`` / ``DOWN`` / ``LEFT`` / ``RIGHT`` constants of the env's module, else from its ``P`` table; the marked cells from
``desc`` (``H`` hole, ``G`` goal), ``_cliff``, else from ``P`` (a cell entered only by ending the episode is a goal, a
cell never entered nor started in a wall). Used by :func:`sb3_course.planning.plot_values`.
"""

import sys
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["GridLayout", "infer_moves"]

# the (row, column) step of the action named so in the env's module (row 0 is the top of the grid)
DIRECTIONS = {"UP": (-1, 0), "DOWN": (1, 0), "LEFT": (0, -1), "RIGHT": (0, 1)}


def _env_name(env: gym.Env) -> str:
    spec = getattr(env, "spec", None)
    return spec.id if spec is not None else type(env.unwrapped).__name__


def _space_text(space: Any) -> str:
    # (one line: a Box's repr spells its bounds out, over several lines for large ones)
    if isinstance(space, spaces.Discrete):
        return f"Discrete({space.n})"
    return f"{type(space).__name__}{getattr(space, 'shape', '')}"


@dataclass(frozen=True)
class GridLayout:
    """
    Where the states of a grid env lie, read from the env (see the module docstring).

    :param shape: ``(n_rows, n_cols)``; state ``s`` is the cell ``divmod(s, n_cols)``, row 0 at the top
    :param n_actions: number of actions
    :param moves: the ``(row, column)`` step of each action that has a direction
    :param kinds: the marked cells, ``state -> "hole" | "goal" | "cliff" | "wall"``: no value or arrow is drawn there
    :param start: the start state when there is a single one (marked ``S``), else None
    :param name: the env's id
    """

    shape: tuple[int, int]
    n_actions: int
    moves: dict[int, tuple[int, int]]
    kinds: dict[int, str]
    start: int | None
    name: str

    @property
    def n_states(self) -> int:
        return self.shape[0] * self.shape[1]

    def cell(self, state: int) -> tuple[int, int]:
        """:return: ``(row, column)`` of a state"""
        return divmod(int(state), self.shape[1])

    @classmethod
    def from_env(cls, env: gym.Env | str) -> "GridLayout":
        """
        :param env: a grid env (wrappers allowed: its unwrapped env is read) or an env id
        :return: its layout
        :raises ValueError: (one line) when the env's states are not the cells of a grid: no ``P`` table, spaces that
            are not ``Discrete`` (CartPole-v1), or more states than cells (Taxi: a state is a position and more)
        """
        if isinstance(env, str):
            env = gym.make(env)
        name, unwrapped = _env_name(env), env.unwrapped
        table = getattr(unwrapped, "P", None)
        obs_space, action_space = unwrapped.observation_space, unwrapped.action_space
        if not (
            isinstance(obs_space, spaces.Discrete) and isinstance(action_space, spaces.Discrete) and isinstance(table, dict)
        ):
            raise ValueError(
                f"{name} is not a grid world: plot_values draws envs whose Discrete states are the cells of a grid, with "
                f"a toy-text P table (FrozenLake-v1, CliffWalking-v1, GridWorld-v0); {name} has {_space_text(obs_space)} "
                f"observations, {_space_text(action_space)} actions and {'a' if isinstance(table, dict) else 'no'} P table"
            )
        shape = _grid_shape(unwrapped, int(obs_space.n), name)
        kinds, start = _marked_cells(unwrapped, table, shape)
        return cls(shape, int(action_space.n), _moves(unwrapped, table, shape), kinds, start, name)


def _grid_shape(unwrapped: gym.Env, n_states: int, name: str) -> tuple[int, int]:
    """:return: the first grid the env describes that has one cell per state"""
    candidates: list[tuple[str, tuple[int, int]]] = []
    desc = getattr(unwrapped, "desc", None)
    if desc is not None and np.ndim(desc) == 2:
        candidates.append(("its map desc", tuple(np.shape(desc))))  # type: ignore[arg-type]
    shape = getattr(unwrapped, "shape", None)
    if isinstance(shape, tuple | list) and len(shape) == 2 and all(isinstance(n, int | np.integer) for n in shape):
        candidates.append(("its shape", (int(shape[0]), int(shape[1]))))
    size = getattr(unwrapped, "size", None)
    if isinstance(size, int | np.integer):
        candidates.append(("its size", (int(size), int(size))))
    n_rows, n_cols = getattr(unwrapped, "nrow", None), getattr(unwrapped, "ncol", None)
    if isinstance(n_rows, int | np.integer) and isinstance(n_cols, int | np.integer):
        candidates.append(("its nrow x ncol", (int(n_rows), int(n_cols))))
    for _, (rows, cols) in candidates:
        if rows * cols == n_states:
            return rows, cols
    found = ", ".join(f"{source} is {rows}x{cols} = {rows * cols} cells" for source, (rows, cols) in candidates)
    raise ValueError(
        f"{name} is not a grid world: its {n_states} states are not the cells of a grid "
        f"({found or 'it has no desc, shape, size or nrow/ncol attribute'}); a state there is more than a position"
    )


def _moves(unwrapped: gym.Env, table: dict, shape: tuple[int, int]) -> dict[int, tuple[int, int]]:
    """The step of each action: the env module's ``UP`` / ``DOWN`` / ``LEFT`` / ``RIGHT``, else :func:`infer_moves`."""
    n_actions = int(unwrapped.action_space.n)  # type: ignore[attr-defined]
    for klass in type(unwrapped).__mro__:
        module = sys.modules.get(klass.__module__)
        named = {getattr(module, name, None): step for name, step in DIRECTIONS.items()}
        if len(named) == len(DIRECTIONS) == n_actions and all(isinstance(a, int) and 0 <= a < n_actions for a in named):
            return dict(sorted(named.items()))  # type: ignore[arg-type]
    return infer_moves(table, shape, n_actions)


def infer_moves(table: dict, shape: tuple[int, int], n_actions: int) -> dict[int, tuple[int, int]]:
    """
    The direction of each action from the ``P`` table: the larger component of the mean step to a neighbouring
    cell (a slippery move's sideways slips cancel out); an action that never moves has none.

    :return: the ``(row, column)`` step of each action that moves
    """
    n_cols = shape[1]
    total = np.zeros((n_actions, 2))
    for state, outcomes_by_action in table.items():
        row, col = divmod(int(state), n_cols)
        for action, outcomes in outcomes_by_action.items():
            for probability, next_state, _, _ in outcomes:
                step = np.subtract(divmod(int(next_state), n_cols), (row, col))
                if np.abs(step).sum() == 1:
                    total[action] += probability * step
    moves = {}
    for action, (d_row, d_col) in enumerate(total):
        if max(abs(d_row), abs(d_col)) > 1e-9:
            moves[action] = (int(np.sign(d_row)), 0) if abs(d_row) > abs(d_col) else (0, int(np.sign(d_col)))
    return moves


def _marked_cells(unwrapped: gym.Env, table: dict, shape: tuple[int, int]) -> tuple[dict[int, str], int | None]:
    """:return: the marked cells (see :class:`GridLayout`) and the single start state (None if several)"""
    initial = getattr(unwrapped, "initial_state_distrib", None)
    starts = np.flatnonzero(initial) if initial is not None else np.array([])
    kinds: dict[int, str] = {}
    desc = getattr(unwrapped, "desc", None)
    if desc is not None and np.shape(desc) == shape:
        # FrozenLake: S start, F frozen, H hole, G goal
        for state, letter in enumerate(np.asarray(desc).reshape(-1).tolist()):
            letter = letter.decode() if isinstance(letter, bytes) else str(letter)
            if letter in ("H", "G"):
                kinds[state] = "hole" if letter == "H" else "goal"
    else:
        cliff = getattr(unwrapped, "_cliff", None)
        if cliff is not None and np.shape(cliff) == shape:
            kinds.update({int(state): "cliff" for state in np.flatnonzero(cliff)})
        # a cell entered only by ending the episode is a goal; a cell never entered nor started in, a wall
        entered: set[int] = set()
        ended: set[int] = set()
        for outcomes_by_action in table.values():
            for outcomes in outcomes_by_action.values():
                for probability, next_state, _, terminated in outcomes:
                    if probability > 0:
                        (ended if terminated else entered).add(int(next_state))
        for state in range(shape[0] * shape[1]):
            if state not in kinds and state in ended - entered:
                kinds[state] = "goal"
            elif state not in kinds and state not in entered | ended and state not in starts:
                kinds[state] = "wall"
    return kinds, int(starts[0]) if len(starts) == 1 else None
