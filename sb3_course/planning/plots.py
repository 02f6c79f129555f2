"""
Pictures of a tabular value function on a grid env, as the lecture draws them (Sutton & Barto, *Reinforcement
Learning: An Introduction*, 2nd ed., figure 4.1): a heat map of ``V`` with its number in each cell, the greedy
action(s) as arrows, the env's holes, cliffs, walls and goals marked.

Everything is read from the env, nothing is known per env id (:class:`~sb3_course.planning.grid.GridLayout`).

Every element drawn carries a ``gid``, so that a picture can be read back (the tests do): ``value:S`` the number of
state ``S``, ``KIND:S`` the patch of a marked cell (``hole``, ``goal``, ``cliff``, ``wall``), ``start:S`` the start
mark, ``arrows`` the ``Quiver`` of the greedy arrows (tail at ``X, Y``, direction ``U, V`` in (column, row) units).
Drawn with matplotlib's Agg canvas (no screen, no pyplot state), imported only when a picture is made.
"""

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sb3_course.planning.dynamic_programming import q_from_v
from sb3_course.planning.grid import GridLayout
from sb3_course.planning.mdp import TabularMDP

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "figure_array",
    "greedy_mask",
    "new_figure",
    "number_size",
    "panel_size",
    "plot_values",
]

# actions whose values are this close (relative to max(1, |max|)) to the best are maximisers too
TIE_TOLERANCE = 1e-9
# how the marked cells are drawn: face colour, hatch, label
CELL_STYLES = {
    "hole": ("#101010", "", "H"),
    "goal": ("#f5c542", "", "G"),
    "cliff": ("#8c564b", "///", ""),
    "wall": ("#7f7f7f", "xx", ""),
}
# the side of a cell in inches (at most: a map is at most 11 inches wide)
CELL = 0.8
# the arrows: from this far from the cell centre, this long (in cells)
ARROW_START, ARROW_LENGTH = 0.3, 0.15


def greedy_mask(q: np.ndarray) -> np.ndarray:
    """:return: ``(n_states, n_actions)``, True for every maximiser of ``Q(s, .)`` (ties: all of them, up to rounding)"""
    best = q.max(axis=1, keepdims=True)
    return q >= best - TIE_TOLERANCE * np.maximum(1.0, np.abs(best))


def new_figure(n_rows: int = 1, n_cols: int = 1, panel: tuple[float, float] = (6.4, 4.8)) -> "Figure":
    """:return: a figure on matplotlib's Agg canvas (no pyplot, no screen) for ``n_rows x n_cols`` panels of this size"""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(panel[0] * n_cols, panel[1] * n_rows), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def panel_size(layout: GridLayout, cell: float = CELL, colorbar: bool = True) -> tuple[float, float]:
    """:return: ``(width, height)`` in inches of one map of ``cell`` inches a cell (at most 11 inches wide)"""
    n_rows, n_cols = layout.shape
    cell = min(cell, 11.0 / n_cols)
    return n_cols * cell + (1.0 if colorbar else 0.2), n_rows * cell + 0.5


def number_size(cell: float, texts: Iterable[str] = ("0.00",)) -> float:
    """
    :return: the font size (points) that fits the widest of ``texts`` in half a cell ``cell`` inches wide (the arrows
        beside it), 4 to 12 points (a digit is about 0.64 em wide, a sign or point 0.4)
    """
    widest = max((sum(0.64 if char.isdigit() else 0.4 for char in text) for text in texts), default=2.3)
    return float(np.clip(0.5 * 72.0 * cell / max(widest, 0.64), 4.0, 12.0))


def figure_array(figure: "Figure") -> np.ndarray:
    """:return: the picture as an ``(height, width, 3)`` uint8 array (for tensorboard)"""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _as_layout(mdp_or_env: "gym.Env | str | TabularMDP | GridLayout") -> tuple[GridLayout, Any]:
    """:return: the layout, and the env (or MDP) to build a :class:`TabularMDP` from"""
    if isinstance(mdp_or_env, GridLayout):
        return mdp_or_env, mdp_or_env.name
    if isinstance(mdp_or_env, TabularMDP):
        # an MDP keeps no grid: its env is made again from its name (give the env itself for a custom map)
        layout = GridLayout.from_env(mdp_or_env.name)
        if layout.n_states != mdp_or_env.n_states:
            raise ValueError(f"The MDP has {mdp_or_env.n_states} states, {mdp_or_env.name} {layout.n_states}: give the env")
        return layout, mdp_or_env
    env = gym.make(mdp_or_env) if isinstance(mdp_or_env, str) else mdp_or_env
    return GridLayout.from_env(env), env


def _greedy(layout: GridLayout, mdp: Any, v: np.ndarray, q: np.ndarray | None, policy: Any, gamma: float | None) -> Any:
    """:return: ``(n_states, n_actions)`` mask of the actions to draw as arrows, or None"""
    shape = (layout.n_states, layout.n_actions)
    if policy is not None:
        policy = np.asarray(policy)
        if policy.shape == shape[:1] and np.issubdtype(policy.dtype, np.integer):
            return np.eye(layout.n_actions, dtype=bool)[policy]
        if policy.shape == shape:
            # pi(a|s) or a mask: the most probable actions
            return policy >= policy.max(axis=1, keepdims=True) - 1e-12
        raise ValueError(f"Invalid policy of shape {policy.shape}: expected an action per state {shape[:1]} or {shape}")
    if q is None and gamma is not None:
        q = q_from_v(mdp if isinstance(mdp, TabularMDP) else TabularMDP.from_env(mdp), v, gamma)
    return None if q is None else greedy_mask(q)


def plot_values(
    mdp_or_env: "gym.Env | str | TabularMDP | GridLayout",
    values: np.ndarray,
    policy: np.ndarray | None = None,
    ax: "Axes | None" = None,
    title: str | None = None,
    *,
    gamma: float | None = None,
    fmt: str = ".2f",
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool = True,
    label: str = "V(s)",
    fontsize: float | None = None,
) -> "Figure":
    """
    Draw the values of a grid env's states: a heat map of ``V`` with the number in each cell, the greedy action(s)
    as arrows (every maximiser on ties), holes, cliffs, walls and goals marked (no value or arrow there: the episode
    ends on entering them, or never enters them).

    :param mdp_or_env: the grid env (wrappers allowed), its id, its :class:`GridLayout` or a :class:`TabularMDP` (its
        env made again from its name, for the grid or for ``gamma``'s look-ahead: give the env itself for a custom map)
    :param values: ``V(s)``, ``(n_states,)``, or ``Q(s, a)``, ``(n_states, n_actions)``: then ``V = max_a Q`` and
        arrows on its maximisers
    :param policy: the arrows instead: an action per state, or ``pi(a|s)`` / a mask (arrows on its most probable
        actions)
    :param ax: draw on these axes (default: a new figure)
    :param title: the axes' title
    :param gamma: with ``V`` alone, arrows on the maximisers of the one-step look-ahead ``r + gamma P V``
        (default: no arrows)
    :param fmt: format of the numbers
    :param cmap: colour map of the heat map
    :param vmin: value of the colour map's low end (default: the least value drawn)
    :param vmax: value of the colour map's high end (default: the largest value drawn)
    :param colorbar: add a colour bar
    :param label: the colour bar's label
    :param fontsize: size of the numbers; default: from the cells' size (:func:`number_size`), on given axes as they
        are placed before drawing (pass it for axes that the figure's layout engine will resize)
    :return: the figure
    :raises ValueError: (one line) for an env that is not a grid world, or values of the wrong shape
    """
    layout, mdp = _as_layout(mdp_or_env)
    values = np.asarray(values, dtype=np.float64)
    n_states, n_actions = layout.n_states, layout.n_actions
    if values.shape not in ((n_states,), (n_states, n_actions)):
        raise ValueError(
            f"Invalid values of shape {values.shape} for {layout.name}: expected {(n_states,)} or {(n_states, n_actions)}"
        )
    q = values if values.ndim == 2 else None
    v = values.max(axis=1) if q is not None else values
    arrows = _greedy(layout, mdp, v, q, policy, gamma)
    shown = np.array([state not in layout.kinds for state in range(n_states)])
    if ax is None:
        ax = new_figure(panel=panel_size(layout, colorbar=colorbar)).add_subplot()
        # (the cells a little smaller than planned once the title and colour bar are in)
        texts = [format(value, fmt) for value in v[shown]]
        fontsize = number_size(0.9 * min(CELL, 11.0 / layout.shape[1]), texts) if fontsize is None else fontsize
    figure = _root_figure(ax)
    low = vmin if vmin is not None else float(v[shown].min()) if shown.any() else 0.0
    high = vmax if vmax is not None else float(v[shown].max()) if shown.any() else 1.0
    if high <= low:
        low, high = low - 0.5, high + 0.5
    grid = np.ma.masked_array(v.reshape(layout.shape), mask=~shown.reshape(layout.shape))
    image = ax.imshow(grid, cmap=cmap, vmin=low, vmax=high, interpolation="nearest")
    if title is not None:
        ax.set_title(title, wrap=True)
    if colorbar:
        figure.colorbar(image, ax=ax, shrink=0.9, label=label)
    colors = _text_colors(image, v)
    _draw_cells(ax, layout, v, shown, colors, fmt, fontsize)
    if arrows is not None:
        _draw_arrows(ax, layout, arrows, shown, colors)
    n_rows, n_cols = layout.shape
    # the cell borders as two line collections (a tick per border costs seconds on a figure of panels)
    ax.hlines(np.arange(-0.5, n_rows), -0.5, n_cols - 0.5, color="white", linewidth=1.0)
    ax.vlines(np.arange(-0.5, n_cols), -0.5, n_rows - 0.5, color="white", linewidth=1.0)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlim(-0.5, n_cols - 0.5)
    ax.set_ylim(n_rows - 0.5, -0.5)
    return figure


def _root_figure(ax: "Axes") -> "Figure":
    """The figure of the axes, not a subfigure (``get_figure(root=True)`` of matplotlib >= 3.10, ``.figure`` before)."""
    from matplotlib.figure import Figure

    try:
        figure = ax.get_figure(root=True)
    except TypeError:  # matplotlib < 3.10
        figure = ax.figure if isinstance(ax.figure, Figure) else ax.figure.figure
    assert isinstance(figure, Figure)
    return figure


def _text_colors(image: Any, values: np.ndarray) -> list[str]:
    """Black on the light cells of the heat map, white on the dark ones."""
    rgba = image.cmap(image.norm(values))
    luminance = rgba[:, :3] @ np.array([0.299, 0.587, 0.114])
    return ["black" if light > 0.5 else "white" for light in luminance]


def _font_size(ax: "Axes", layout: GridLayout, texts: list[str]) -> float:
    """The numbers' size for the axes as they are placed now."""
    position, (width, height) = ax.get_position(), _root_figure(ax).get_size_inches()
    return number_size(min(position.width * width / layout.shape[1], position.height * height / layout.shape[0]), texts)


def _draw_cells(
    ax: "Axes", layout: GridLayout, v: np.ndarray, shown: np.ndarray, colors: list[str], fmt: str, size: float | None
) -> None:
    from matplotlib.patches import Rectangle

    texts = [format(value, fmt) for value in v]
    if size is None:
        size = _font_size(ax, layout, [text for text, show in zip(texts, shown, strict=True) if show])
    for state in range(layout.n_states):
        row, col = layout.cell(state)
        kind = layout.kinds.get(state)
        if kind is None:
            ax.text(col, row, texts[state], ha="center", va="center", fontsize=size, color=colors[state], gid=f"value:{state}")
            continue
        face, hatch, letter = CELL_STYLES[kind]
        rectangle = Rectangle(
            (col - 0.5, row - 0.5), 1.0, 1.0, facecolor=face, hatch=hatch, edgecolor="white", gid=f"{kind}:{state}"
        )
        ax.add_patch(rectangle)
        if letter:
            color = "white" if kind == "hole" else "black"
            ax.text(col, row, letter, ha="center", va="center", fontsize=1.3 * size, fontweight="bold", color=color)
    if layout.start is not None and shown[layout.start]:
        row, col = layout.cell(layout.start)
        ax.text(
            col - 0.45,
            row - 0.45,
            "S",
            ha="left",
            va="top",
            fontsize=0.8 * size,
            fontweight="bold",
            color=colors[layout.start],
            gid=f"start:{layout.start}",
        )


def _draw_arrows(ax: "Axes", layout: GridLayout, arrows: np.ndarray, shown: np.ndarray, colors: list[str]) -> None:
    """One arrow per maximiser, from near the cell's centre towards the neighbour it leads to."""
    # (tail x, tail y, step x, step y) in (column, row) units, and the colour, of each arrow
    drawn = [
        (col + ARROW_START * d_col, row + ARROW_START * d_row, ARROW_LENGTH * d_col, ARROW_LENGTH * d_row, colors[state])
        for state in np.flatnonzero(shown).tolist()
        for (row, col) in [layout.cell(state)]
        for (d_row, d_col) in [layout.moves[a] for a in np.flatnonzero(arrows[state]).tolist() if a in layout.moves]
    ]
    if drawn:
        tails_x, tails_y, steps_x, steps_y, arrow_colors = zip(*drawn, strict=True)
        # angles and lengths in data units, rows growing downwards as the image's
        ax.quiver(
            tails_x,
            tails_y,
            steps_x,
            steps_y,
            color=list(arrow_colors),
            angles="xy",
            scale_units="xy",
            scale=1.0,
            pivot="tail",
            units="xy",
            width=0.035,
            headwidth=3.0,
            headlength=3.0,
            headaxislength=2.6,
            gid="arrows",
        )
