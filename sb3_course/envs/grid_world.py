"""
The grid world of the dynamic-programming lecture: Sutton & Barto, *Reinforcement Learning: An Introduction*
(2nd ed.), example 4.1.
"""

from contextlib import closing
from io import StringIO
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.toy_text.utils import categorical_sample

RIGHT, LEFT, UP, DOWN = 0, 1, 2, 3
ACTION_NAMES = ("Right", "Left", "Up", "Down")
# (row, column) move of each action
_MOVES = ((0, 1), (0, -1), (-1, 0), (1, 0))


class GridWorldEnv(gym.Env):
    """
    A ``size`` x ``size`` grid (4 x 4 in the lecture); the top-left and bottom-right cells are terminal.

    - Observations: the cell ``row * size + column``, ``Discrete(size ** 2)``.
    - Actions: ``0`` right, ``1`` left, ``2`` up, ``3`` down; a move off the grid leaves the agent where it is.
    - Reward: ``-1`` on every transition until a terminal cell is entered (undiscounted: ``V*(s)`` is minus the
      number of steps to the nearest terminal corner).
    - Start: a non-terminal cell drawn uniformly.
    - ``P[s][a] = [(1.0, next_state, reward, terminated)]`` as in gymnasium's toy-text envs (a terminal cell loops
      on itself with reward 0, as FrozenLake's holes), so the planning functions of :mod:`sb3_course.planning`
      solve it exactly.

    Registered as ``GridWorld-v0`` (with ``max_episode_steps=100``) when ``sb3_course`` is imported.

    :param render_mode: ``None``, ``"ansi"`` (text) or ``"rgb_array"`` (an image, for ``record-video``; SB3's
        ``make_vec_env`` asks for it by default)
    :param size: side of the grid, at least 2
    """

    # an instance attribute in gymnasium.Env (hence not a ClassVar)
    metadata: dict[str, Any] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None, size: int = 4):
        if size < 2:
            raise ValueError(f"Invalid size={size!r}: expected an integer >= 2")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Invalid render_mode={render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        self.size = size
        self.render_mode = render_mode
        n_states = size * size
        self.terminal_states = (0, n_states - 1)
        self.observation_space = spaces.Discrete(n_states)
        self.action_space = spaces.Discrete(len(_MOVES))
        self.P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for s in range(n_states):
            row, col = divmod(s, size)
            self.P[s] = {}
            for a, (d_row, d_col) in enumerate(_MOVES):
                if s in self.terminal_states:
                    self.P[s][a] = [(1.0, s, 0.0, True)]
                    continue
                new_row = min(max(row + d_row, 0), size - 1)
                new_col = min(max(col + d_col, 0), size - 1)
                new_state = new_row * size + new_col
                self.P[s][a] = [(1.0, new_state, -1.0, new_state in self.terminal_states)]
        self.initial_state_distrib = np.ones(n_states)
        self.initial_state_distrib[list(self.terminal_states)] = 0.0
        self.initial_state_distrib /= self.initial_state_distrib.sum()
        self.s = int(categorical_sample(self.initial_state_distrib, np.random.default_rng(0)))
        self.lastaction: int | None = None

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        ((probability, next_state, reward, terminated),) = self.P[self.s][int(action)]
        self.s = next_state
        self.lastaction = int(action)
        return int(next_state), float(reward), bool(terminated), False, {"prob": probability}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        self.s = int(categorical_sample(self.initial_state_distrib, self.np_random))
        self.lastaction = None
        return self.s, {"prob": 1.0}

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode, "
                'e.g. gym.make("GridWorld-v0", render_mode="ansi")'
            )
            return None
        if self.render_mode == "rgb_array":
            return self._render_rgb()
        return self._render_text()

    def _render_text(self) -> str:
        with closing(StringIO()) as outfile:
            if self.lastaction is not None:
                outfile.write(f"  ({ACTION_NAMES[self.lastaction]})\n")
            for row in range(self.size):
                cells = []
                for col in range(self.size):
                    s = row * self.size + col
                    cells.append("x" if s == self.s else "T" if s in self.terminal_states else ".")
                outfile.write(" ".join(cells) + "\n")
            return outfile.getvalue()

    def _render_rgb(self, cell: int = 32) -> np.ndarray:
        # white cells, grey terminal corners, a red agent, dark grid lines
        colors = np.full((self.size * self.size, 3), 255, dtype=np.uint8)
        colors[list(self.terminal_states)] = (160, 160, 160)
        colors[self.s] = (220, 40, 40)
        image = np.kron(colors.reshape(self.size, self.size, 3), np.ones((cell, cell, 1), dtype=np.uint8))
        image[::cell, :], image[:, ::cell] = 60, 60
        return image
