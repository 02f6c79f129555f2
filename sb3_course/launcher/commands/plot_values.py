"""
``sb3-course plot-values``: the values of a grid env's states as the lecture draws them (numbers in the cells, greedy
arrows, holes / cliffs / goals marked; :func:`sb3_course.planning.plot_values`), for

- the exact solution (``--algo value-iteration`` or ``policy-iteration``, the default being value iteration);
- a saved model's table (``--model ZIP``, loaded un-pickling nothing), beside the exact one with ``--exact``;
- the first ``K`` sweeps of value iteration from ``V_0 = 0`` (``--iterations K``): one figure of small panels, or a
  GIF (``-o FILE.gif``), where the values spread out from the goal one step per sweep.

Everything heavy (gymnasium, matplotlib, torch) is imported inside :func:`run`: ``--help`` stays fast.
"""

import argparse
import ast
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from sb3_course.planning.grid import GridLayout

HELP = "draw a grid env's values and greedy arrows: exact, of a saved tabular model, or value iteration's first sweeps"
ALGOS = ("value-iteration", "policy-iteration")
DEFAULT_GAMMA = 0.99
# (value iteration's panels: inches a cell; the GIF's frames a second)
PANEL_CELL, GIF_FPS = 0.55, 2


class _OneLineParser(argparse.ArgumentParser):
    """argparse's parser whose errors are one line, ``PROG: error: MESSAGE``, exit status 2 (as the launcher's)."""

    def error(self, message: str) -> NoReturn:
        text = "; ".join(line.strip() for line in str(message).splitlines() if line.strip())
        self.exit(2, f"{self.prog}: error: {text}\n")


def make_parser(prog: str) -> argparse.ArgumentParser:
    """:return: the command's parser"""
    parser = _OneLineParser(
        prog=prog,
        description="Draw the values of a grid env (FrozenLake-v1 of any map, CliffWalking-v1, GridWorld-v0): the "
        "number in each cell, the greedy actions as arrows (every one on ties), holes, cliffs and goals marked.",
    )
    parser.add_argument("--env", required=True, help="a grid env id, e.g. FrozenLake-v1, FrozenLake8x8-v1, CliffWalking-v1")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="keyword arguments of gym.make, the values Python literals (e.g. is_slippery:False)",
    )
    parser.add_argument(
        "--model",
        help="a saved model (.zip) of the env: its table's greedy values and arrows "
        "(QLearning, SARSA, ExpectedSARSA; FQI or DQN trained on one-hot observations)",
    )
    parser.add_argument(
        "--model-algo",
        metavar="NAME",
        help="the algorithm that saved --model, e.g. qlearning (default: "
        "the zoo's folder LOG/NAME/ENV_N/ of the zip, else found from the zip)",
    )
    parser.add_argument("--algo", choices=ALGOS, help="solve the env exactly by this method (default: value-iteration)")
    parser.add_argument(
        "--gamma", type=float, help=f"discount of the exact solution (default: the model's, else {DEFAULT_GAMMA})"
    )
    parser.add_argument("--iterations", type=int, metavar="K", help="the first K sweeps of value iteration, a panel each")
    parser.add_argument("--exact", action="store_true", help="with --model: the exact map beside it, and their difference")
    parser.add_argument("--dpi", type=int, default=100, help="dots per inch of the picture")
    parser.add_argument("-o", "--output", required=True, help="the picture: .png, .pdf, .svg, ...; .gif with --iterations")
    return parser


def _check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The combinations of options that mean nothing, refused before anything is made."""
    gif = Path(args.output).suffix.lower() == ".gif"
    if args.iterations is not None and args.iterations < 1:
        parser.error(f"argument --iterations: expected an integer K >= 1, got {args.iterations}")
    if args.iterations is not None and (args.model is not None or args.algo == "policy-iteration"):
        parser.error("--iterations draws the sweeps of value iteration: not with --model or --algo policy-iteration")
    if args.exact and args.model is None:
        parser.error("--exact compares a --model with the exact solution: give --model ZIP")
    if args.model is not None and args.algo is not None and not args.exact:
        parser.error("--algo solves the env exactly: with --model, add --exact to draw both")
    if gif and args.iterations is None:
        parser.error("a GIF shows the sweeps of value iteration: give --iterations K (or -o FILE.png)")
    if args.dpi < 1:
        parser.error(f"argument --dpi: expected an integer >= 1, got {args.dpi}")


def _env_kwargs(parser: argparse.ArgumentParser, items: list[str]) -> dict[str, Any]:
    """``KEY:VALUE`` items, each value a Python literal (a word that is none is kept as a string)."""
    kwargs: dict[str, Any] = {}
    for item in items:
        key, colon, text = item.partition(":")
        if not colon or not key.isidentifier():
            parser.error(f"argument --env-kwargs: invalid {item!r}: expected KEY:VALUE, e.g. is_slippery:False")
        try:
            kwargs[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            kwargs[key] = text
    return kwargs


def run(prog: str, argv: list[str]) -> None:
    """
    ``sb3-course plot-values``: see the module docstring; a user error is one line on stderr, exit status 2.

    :param prog: the program name of the messages, e.g. ``"sb3-course plot-values"``
    :param argv: the arguments after the command's name
    """
    parser = make_parser(prog)
    args = parser.parse_args(argv)
    _check_arguments(parser, args)
    env_kwargs = _env_kwargs(parser, args.env_kwargs)
    import gymnasium as gym
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    output = Path(args.output)
    formats = {*FigureCanvasAgg.get_supported_filetypes(), "gif"}
    if output.suffix.lower().lstrip(".") not in formats:
        parser.error(f"argument -o/--output: unknown picture format {output.suffix!r}, expected one of {sorted(formats)}")
    model_path = None
    if args.model is not None:
        model_path = Path(args.model) if Path(args.model).is_file() else Path(f"{args.model}.zip")
        if not model_path.is_file():
            parser.error(f"argument --model: no saved model {args.model!r}")
    try:
        _draw(args, gym.make(args.env, **env_kwargs), model_path, output)
    except (ValueError, OSError, gym.error.Error) as error:
        parser.error(str(error) or type(error).__name__)
    print(f"Saved {output}")


def _draw(args: argparse.Namespace, env: Any, model_path: Path | None, output: Path) -> None:
    """Make the picture the arguments ask for and save it to ``output``."""
    # (registers GridWorld-v0 with gymnasium, for the env ids of the course)
    import sb3_course.envs  # noqa: F401
    from sb3_course.planning import GridLayout, TabularMDP, plot_values, policy_iteration, value_iteration

    layout = GridLayout.from_env(env)
    mdp = TabularMDP.from_env(env)
    model, learned = None, None
    if model_path is not None:
        model, learned = _learned_values(model_path, args.model_algo, layout)
    gamma = args.gamma if args.gamma is not None else float(getattr(model, "gamma", DEFAULT_GAMMA))
    output.parent.mkdir(parents=True, exist_ok=True)
    if args.iterations is not None:
        frames = value_iteration_frames(mdp, gamma, args.iterations)
        if output.suffix.lower() == ".gif":
            save_gif(layout, frames, gamma, output, args.dpi)
            return
        figure = frames_figure(layout, frames, gamma)
    else:
        algo = args.algo or ALGOS[0]
        exact = (policy_iteration if algo == "policy-iteration" else value_iteration)(mdp, gamma=gamma).q
        exact_title = f"V* and greedy actions ({algo}, gamma={gamma:g})"
        if learned is None:
            figure = plot_values(layout, exact, title=f"{layout.name}: {exact_title}")
        else:
            learned_title = f"{type(model).__name__} ({model_path.name if model_path else ''}): max_a Q and greedy actions"
            if args.exact:
                figure = comparison_figure(layout, learned, exact, learned_title, exact_title)
            else:
                figure = plot_values(layout, learned, title=f"{layout.name}: {learned_title}")
    figure.savefig(output, dpi=args.dpi)


def _load_model(path: Path, algo: str | None) -> Any:
    """
    The saved model, loaded un-pickling nothing (:func:`~sb3_course.common.safe_load.safe_load`), by ``algo``, else by
    the algorithm the zoo's folders name (``LOG/ALGO/ENV_N/ENV.zip``: the tabular methods save the same table, their
    zips cannot tell them apart), else by the one the zip names.
    """
    from sb3_course.common.safe_load import safe_load

    if algo is not None:
        return safe_load(path, device="cpu", algo=algo)
    try:
        return safe_load(path, device="cpu", algo=path.resolve().parent.parent.name)
    except ValueError:
        pass
    try:
        return safe_load(path, device="cpu")
    except ValueError as error:
        raise ValueError(str(error).replace("pass algo=", "give --model-algo NAME")) from error


def _learned_values(path: Path, algo: str | None, layout: "GridLayout") -> tuple[Any, Any]:
    """:return: the saved model and its ``Q(s, a)`` (or ``V(s)``) of every state"""
    from sb3_course.callbacks.value_map import grid_observations, model_values
    from sb3_course.common.value_estimates import value_estimate

    model = _load_model(path, algo)
    observations = grid_observations(model.observation_space, layout)
    return model, model_values(value_estimate(model, "plot-values"), observations, model.action_space)


def value_iteration_frames(mdp: Any, gamma: float, n_sweeps: int) -> list[tuple[Any, Any]]:
    """
    :param mdp: the :class:`~sb3_course.planning.TabularMDP`
    :param gamma: discount factor
    :param n_sweeps: number of sweeps ``K``
    :return: for each sweep ``k = 1..K`` of value iteration from ``V_0 = 0``: ``V_k`` and the mask of its greedy
        actions, the maximisers of ``r + gamma P V_k``
    """
    import numpy as np

    from sb3_course.planning.dynamic_programming import q_from_v
    from sb3_course.planning.plots import greedy_mask

    v, frames = np.zeros(mdp.n_states), []
    for _ in range(n_sweeps):
        v = q_from_v(mdp, v, gamma).max(axis=1)
        frames.append((v, greedy_mask(q_from_v(mdp, v, gamma))))
    return frames


def _value_range(layout: "GridLayout", values: list[Any]) -> tuple[float, float]:
    """:return: the least and largest of the values drawn (the unmarked cells), over several maps"""
    import numpy as np

    shown = [state for state in range(layout.n_states) if state not in layout.kinds]
    drawn = np.concatenate([np.asarray(v)[shown] for v in values]) if shown else np.zeros(1)
    return float(drawn.min()), float(drawn.max())


def _number_size(layout: "GridLayout", values: list[Any], cell: float) -> float:
    """The numbers' size for cells of about ``cell`` inches: given, as a layout engine resizes the axes afterwards."""
    from sb3_course.planning.plots import number_size

    shown = [state for state in range(layout.n_states) if state not in layout.kinds]
    # (the cells a little smaller than planned once the titles and colour bars are in)
    return number_size(0.9 * min(cell, 11.0 / layout.shape[1]), [f"{v[state]:.2f}" for v in values for state in shown])


def frames_figure(layout: "GridLayout", frames: list[tuple[Any, Any]], gamma: float) -> "Figure":
    """:return: one figure, a small panel per sweep on one colour scale (:func:`value_iteration_frames`)"""
    from sb3_course.planning.plots import new_figure, panel_size, plot_values

    n_rows, n_cols = layout.shape
    # about 4:3 overall, the last row as full as can be
    target = math.sqrt(len(frames) * 4 / 3 * n_rows / n_cols)
    near = [c for c in range(max(1, math.floor(target) - 1), math.ceil(target) + 2) if c <= len(frames)] or [1]
    columns = min(near, key=lambda c: (-len(frames) % c, abs(c - target)))
    rows = math.ceil(len(frames) / columns)
    figure = new_figure(rows, columns, panel_size(layout, cell=PANEL_CELL, colorbar=False))
    low, high = _value_range(layout, [v for v, _ in frames])
    size = _number_size(layout, [v for v, _ in frames], PANEL_CELL)
    for k, (v, greedy) in enumerate(frames, start=1):
        ax = figure.add_subplot(rows, columns, k)
        plot_values(layout, v, greedy, ax, f"sweep {k}", vmin=low, vmax=high, colorbar=False, fontsize=size)
    figure.colorbar(figure.axes[0].images[0], ax=figure.axes, shrink=0.6, label="V_k(s)")
    figure.suptitle(f"{layout.name}: value iteration from V_0 = 0 (gamma={gamma:g}), greedy actions of each V_k")
    return figure


def save_gif(layout: "GridLayout", frames: list[tuple[Any, Any]], gamma: float, path: Path, dpi: int = 100) -> None:
    """Write the sweeps as a GIF, a frame each on one colour scale, with matplotlib's ``PillowWriter``."""
    from matplotlib.animation import PillowWriter

    from sb3_course.planning.plots import CELL, new_figure, panel_size, plot_values

    figure = new_figure(panel=panel_size(layout))
    low, high = _value_range(layout, [v for v, _ in frames])
    size = _number_size(layout, [v for v, _ in frames], CELL)
    writer = PillowWriter(fps=GIF_FPS)
    with writer.saving(figure, str(path), dpi):
        for k, (v, greedy) in enumerate(frames, start=1):
            figure.clear()
            title = f"{layout.name}: value iteration, sweep {k} (gamma={gamma:g})"
            plot_values(layout, v, greedy, figure.add_subplot(), title, vmin=low, vmax=high, label="V_k(s)", fontsize=size)
            writer.grab_frame()


def comparison_figure(layout: "GridLayout", learned: Any, exact: Any, learned_title: str, exact_title: str) -> "Figure":
    """
    :param learned: the model's ``Q(s, a)`` (or ``V(s)``)
    :param exact: the exact ``Q*(s, a)``
    :return: the learned and exact maps on one colour scale, and the difference ``V_learned(s) - V*(s)`` of each state
    """
    import numpy as np

    from sb3_course.planning.plots import CELL, new_figure, panel_size, plot_values

    v_learned = learned.max(axis=1) if learned.ndim == 2 else learned
    difference = v_learned - exact.max(axis=1)
    size = _number_size(layout, [v_learned, exact.max(axis=1), difference], CELL)
    # wide grids one above the other, the others side by side
    rows, columns = (3, 1) if layout.shape[1] > layout.shape[0] else (1, 3)
    figure = new_figure(rows, columns, panel_size(layout))
    low, high = _value_range(layout, [v_learned, exact.max(axis=1)])
    axes = [figure.add_subplot(rows, columns, i) for i in (1, 2, 3)]
    plot_values(layout, learned, ax=axes[0], title=learned_title, vmin=low, vmax=high, fontsize=size)
    plot_values(layout, exact, ax=axes[1], title=exact_title, vmin=low, vmax=high, fontsize=size)
    shown = [state for state in range(layout.n_states) if state not in layout.kinds]
    largest = float(np.abs(difference[shown]).max()) if shown else 0.0
    bound = largest if largest > 0 else 1.0
    plot_values(
        layout,
        difference,
        ax=axes[2],
        title="learned - exact",
        cmap="coolwarm",
        vmin=-bound,
        vmax=bound,
        label="difference",
        fontsize=size,
    )
    figure.suptitle(f"{layout.name}: learned and exact values, largest |difference| {largest:.2f}")
    return figure
