"""
Pictures of tabular values (issue 23): ``sb3_course.planning.plot_values``, the ``plot-values`` command and
``ValueMapCallback``. Every check reads the picture back from matplotlib's artists: the numbers from ``ax.texts``, the
arrows from the ``Quiver``, the marked cells from the patches (each carries a ``gid``, see sb3_course.planning.plots).
"""

import ast
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.toy_text.frozen_lake import MAPS, generate_random_map
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image as PILImage
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI, QLearning
from sb3_course.callbacks import ValueMapCallback
from sb3_course.launcher.commands import plot_values as command
from sb3_course.planning import GridLayout, TabularMDP, plot_values, value_iteration
from sb3_course.planning.grid import infer_moves
from sb3_course.wrappers import OneHotObservation

PROG = "sb3-course plot-values"
# the (row, column) step of each action, as each env's documentation gives it
FROZEN_LAKE_MOVES = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0)}  # left, down, right, up
CLIFF_MOVES = {0: (-1, 0), 1: (0, 1), 2: (1, 0), 3: (0, -1)}  # up, right, down, left
GRID_WORLD_MOVES = {0: (0, 1), 1: (0, -1), 2: (-1, 0), 3: (1, 0)}  # right, left, up, down


def _letters(desc: list[str], letter: str) -> set[int]:
    return {state for state, cell in enumerate("".join(desc)) if cell == letter}


# env id -> (shape, moves, {kind: cells})
ENVS = {
    "FrozenLake-v1": ((4, 4), FROZEN_LAKE_MOVES, {"hole": _letters(MAPS["4x4"], "H"), "goal": {15}}),
    "FrozenLake8x8-v1": ((8, 8), FROZEN_LAKE_MOVES, {"hole": _letters(MAPS["8x8"], "H"), "goal": {63}}),
    "CliffWalking-v1": ((4, 12), CLIFF_MOVES, {"cliff": set(range(37, 47)), "goal": {47}}),
    "GridWorld-v0": ((4, 4), GRID_WORLD_MOVES, {"goal": {0, 15}}),
}


# ---- reading a picture back -----------------------------------------------------------------------------------------


def _map_axes(figure) -> list:
    """The axes that hold a map (not the colour bars), in the order drawn."""
    return [ax for ax in figure.axes if ax.images]


def value_texts(ax) -> dict[int, tuple[str, tuple[float, float]]]:
    """state -> (its number as drawn, where)"""
    found = {}
    for text in ax.texts:
        gid = text.get_gid() or ""
        if gid.startswith("value:"):
            found[int(gid.split(":")[1])] = (text.get_text(), tuple(text.get_position()))
    return found


def arrows(ax, n_cols: int) -> set[tuple[int, tuple[int, int]]]:
    """(state, (row step, column step)) of every arrow drawn"""
    quivers = [artist for artist in ax.collections if artist.get_gid() == "arrows"]
    if not quivers:
        return set()
    (quiver,) = quivers
    drawn = set()
    for x, y, u, v in zip(quiver.X, quiver.Y, np.asarray(quiver.U), np.asarray(quiver.V), strict=True):
        # the tail lies near the centre of its cell
        drawn.add((int(np.rint(y)) * n_cols + int(np.rint(x)), (int(np.sign(v)), int(np.sign(u)))))
    return drawn


def marked(ax) -> dict[str, set[int]]:
    """kind -> the cells marked so"""
    found: dict[str, set[int]] = {}
    for patch in ax.patches:
        kind, _, state = (patch.get_gid() or "").partition(":")
        if state:
            found.setdefault(kind, set()).add(int(state))
    return found


def expected_arrows(q: np.ndarray, moves: dict, shown: set[int]) -> set[tuple[int, tuple[int, int]]]:
    return {(s, moves[a]) for s in shown for a in range(q.shape[1]) if q[s, a] == q[s].max()}


def _random_q(n_states: int, seed: int) -> np.ndarray:
    # few distinct values: many ties
    return np.random.default_rng(seed).integers(-3, 3, size=(n_states, 4)).astype(np.float64) / 4


# ---- plot_values ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ENVS)
def test_cell_texts_are_the_values(env_id: str) -> None:
    (n_rows, n_cols), _, kinds = ENVS[env_id]
    values = np.random.default_rng(0).uniform(-5, 5, size=n_rows * n_cols)
    (ax,) = _map_axes(plot_values(env_id, values))
    texts = value_texts(ax)
    shown = set(range(n_rows * n_cols)) - set().union(*kinds.values())
    assert set(texts) == shown
    for state, (text, position) in texts.items():
        assert text == f"{values[state]:.2f}"
        assert position == (state % n_cols, state // n_cols)


@pytest.mark.parametrize("env_id", ENVS)
def test_arrows_point_to_every_maximiser(env_id: str) -> None:
    (n_rows, n_cols), moves, kinds = ENVS[env_id]
    q = _random_q(n_rows * n_cols, 1)
    (ax,) = _map_axes(plot_values(env_id, q))
    shown = set(range(n_rows * n_cols)) - set().union(*kinds.values())
    assert arrows(ax, n_cols) == expected_arrows(q, moves, shown)
    # V = max_a Q in the cells
    assert {s: text for s, (text, _) in value_texts(ax).items()} == {s: f"{q[s].max():.2f}" for s in shown}


@pytest.mark.parametrize("env_id", ENVS)
def test_marked_cells(env_id: str) -> None:
    (n_rows, n_cols), _, kinds = ENVS[env_id]
    (ax,) = _map_axes(plot_values(env_id, np.zeros(n_rows * n_cols)))
    assert marked(ax) == kinds
    layout = GridLayout.from_env(env_id)
    assert layout.shape == (n_rows, n_cols)
    start = [text.get_gid() for text in ax.texts if (text.get_gid() or "").startswith("start:")]
    # one start cell (FrozenLake's S, CliffWalking's bottom-left); GridWorld starts anywhere
    assert start == ([] if env_id == "GridWorld-v0" else [f"start:{layout.start}"])


def test_grid_world_exact_solution() -> None:
    """Sutton & Barto's figure 4.1: V* is minus the distance to the nearest corner, arrows along the shortest paths."""
    result = value_iteration("GridWorld-v0", gamma=1.0)
    (ax,) = _map_axes(plot_values("GridWorld-v0", result.q))
    distance = {s: min(s // 4 + s % 4, 6 - s // 4 - s % 4) for s in range(1, 15)}
    assert {s: text for s, (text, _) in value_texts(ax).items()} == {s: f"{-d:.2f}" for s, d in distance.items()}
    drawn = arrows(ax, 4)
    assert {step for s, step in drawn if s == 1} == {(0, -1)}
    assert {step for s, step in drawn if s == 5} == {(0, -1), (-1, 0)}
    # (1, 2) is 3 steps from both corners: all four moves are optimal
    assert {step for s, step in drawn if s == 6} == set(GRID_WORLD_MOVES.values())


@pytest.mark.parametrize("env_id", ["FrozenLake-v1", "CliffWalking-v1"])
def test_values_with_gamma_draw_the_look_ahead_maximisers(env_id: str) -> None:
    (n_rows, n_cols), moves, kinds = ENVS[env_id]
    result = value_iteration(env_id, gamma=0.9)
    shown = set(range(n_rows * n_cols)) - set().union(*kinds.values())
    (from_q,) = _map_axes(plot_values(env_id, result.q))
    (from_v,) = _map_axes(plot_values(env_id, result.v, gamma=0.9))
    assert arrows(from_v, n_cols) == arrows(from_q, n_cols)
    best = np.isclose(result.q, result.q.max(axis=1, keepdims=True), rtol=0, atol=1e-9)
    assert arrows(from_q, n_cols) == {(s, moves[a]) for s in shown for a in np.flatnonzero(best[s]).tolist()}
    # V alone, no gamma: numbers, no arrows
    (bare,) = _map_axes(plot_values(env_id, result.v))
    assert arrows(bare, n_cols) == set() and len(value_texts(bare)) == len(shown)


def test_policy_arrows() -> None:
    policy = np.arange(16) % 4
    (ax,) = _map_axes(plot_values("FrozenLake-v1", np.zeros(16), policy=policy))
    shown = set(range(16)) - ENVS["FrozenLake-v1"][2]["hole"] - {15}
    assert arrows(ax, 4) == {(s, FROZEN_LAKE_MOVES[s % 4]) for s in shown}
    # pi(a|s): its most probable actions
    stochastic = np.full((16, 4), 0.1)
    stochastic[:, 2] = stochastic[:, 3] = 0.35
    (ax,) = _map_axes(plot_values("FrozenLake-v1", np.zeros(16), policy=stochastic))
    assert arrows(ax, 4) == {(s, FROZEN_LAKE_MOVES[a]) for s in shown for a in (2, 3)}


def test_other_inputs() -> None:
    values = np.linspace(0, 1, 16)
    expected = value_texts(_map_axes(plot_values("FrozenLake-v1", values))[0])
    for source in (gym.make("FrozenLake-v1"), TabularMDP.from_env("FrozenLake-v1"), GridLayout.from_env("FrozenLake-v1")):
        assert value_texts(_map_axes(plot_values(source, values))[0]) == expected
    # on given axes, with a title: the figure of those axes
    figure = plot_values("FrozenLake-v1", values, title="V")
    ax = figure.axes[0]
    assert plot_values("FrozenLake-v1", values, ax=ax) is figure and ax.get_title() == "V"
    with pytest.raises(ValueError, match="Invalid values of shape"):
        plot_values("FrozenLake-v1", np.zeros(15))
    with pytest.raises(ValueError, match="Invalid policy"):
        plot_values("FrozenLake-v1", values, policy=np.zeros(3, dtype=int))


def test_custom_map() -> None:
    desc = ["SFFH", "FHFG"]
    env = gym.make("FrozenLake-v1", desc=desc, is_slippery=False)
    q = _random_q(8, 2)
    (ax,) = _map_axes(plot_values(env, q))
    assert marked(ax) == {"hole": {3, 5}, "goal": {7}}
    assert arrows(ax, 4) == expected_arrows(q, FROZEN_LAKE_MOVES, {0, 1, 2, 4, 6})


@given(
    size=st.integers(2, 8),
    p=st.floats(0.6, 1.0),
    map_seed=st.integers(0, 2**16),
    value_seed=st.integers(0, 2**16),
    slippery=st.booleans(),
)
def test_random_frozen_lake_maps(size: int, p: float, map_seed: int, value_seed: int, slippery: bool) -> None:
    desc = generate_random_map(size, p, map_seed)
    env = gym.make("FrozenLake-v1", desc=desc, is_slippery=slippery)
    q = _random_q(size * size, value_seed)
    (ax,) = _map_axes(plot_values(env, q))
    holes, goals = _letters(desc, "H"), _letters(desc, "G")
    assert marked(ax) == {kind: cells for kind, cells in (("hole", holes), ("goal", goals)) if cells}
    shown = set(range(size * size)) - holes - goals
    texts = value_texts(ax)
    assert set(texts) == shown
    assert all(texts[s] == (f"{q[s].max():.2f}", (s % size, s // size)) for s in shown)
    assert arrows(ax, size) == expected_arrows(q, FROZEN_LAKE_MOVES, shown)


class _PlainGrid(gym.Env):
    """A toy-text env's table, shape and spaces, without its module's action constants nor its cliff."""

    def __init__(self, source: gym.Env):
        unwrapped = source.unwrapped
        self.P, self.shape = unwrapped.P, tuple(int(n) for n in unwrapped.shape)  # type: ignore[attr-defined]
        self.observation_space, self.action_space = unwrapped.observation_space, unwrapped.action_space
        self.initial_state_distrib = unwrapped.initial_state_distrib  # type: ignore[attr-defined]


@pytest.mark.parametrize("env_id", ENVS)
def test_moves_inferred_from_the_table(env_id: str) -> None:
    kwargs = {} if env_id == "GridWorld-v0" else {"is_slippery": False}
    env = gym.make(env_id, **kwargs).unwrapped
    (shape, moves, _) = ENVS[env_id]
    assert GridLayout.from_env(env).moves == moves
    assert infer_moves(env.P, shape, 4) == moves  # type: ignore[attr-defined]


def test_cells_from_the_table() -> None:
    """Without constants nor _cliff: directions from P, the goal entered by ending, the never-entered cliff a wall."""
    layout = GridLayout.from_env(_PlainGrid(gym.make("CliffWalking-v1")))
    assert layout.moves == CLIFF_MOVES
    assert layout.kinds == {**{s: "wall" for s in range(37, 47)}, 47: "goal"}
    (ax,) = _map_axes(plot_values(layout, np.zeros(48)))
    assert marked(ax) == {"wall": set(range(37, 47)), "goal": {47}}


@pytest.mark.parametrize("env_id", ["Taxi-v4", "CartPole-v1"])
def test_not_a_grid_world(env_id: str) -> None:
    with pytest.raises(ValueError, match=f"{env_id} is not a grid world") as error:
        plot_values(env_id, np.zeros(500))
    assert "\n" not in str(error.value)
    if env_id == "Taxi-v4":
        assert "500 states" in str(error.value) and "7x11" in str(error.value)


# ---- the command ----------------------------------------------------------------------------------------------------


def _run(argv: list[str]) -> None:
    command.run(PROG, argv)


def test_command_exact(tmp_path: Path) -> None:
    for algo in command.ALGOS:
        output = tmp_path / f"{algo}.png"
        _run(["--env", "GridWorld-v0", "--algo", algo, "--gamma", "1", "-o", str(output)])
        assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _run(["--env", "FrozenLake-v1", "--env-kwargs", "map_name:8x8", "is_slippery:False", "-o", str(tmp_path / "8x8.png")])
    assert (tmp_path / "8x8.png").is_file()


def test_command_iterations(tmp_path: Path) -> None:
    _run(["--env", "FrozenLake8x8-v1", "--iterations", "3", "-o", str(tmp_path / "frames.png")])
    assert PILImage.open(tmp_path / "frames.png").format == "PNG"
    _run(["--env", "FrozenLake8x8-v1", "--iterations", "3", "-o", str(tmp_path / "frames.gif")])
    with PILImage.open(tmp_path / "frames.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 3


def test_value_iteration_frames() -> None:
    """Sweep k shows V_k of value iteration from 0; on the deterministic 8x8 lake a value spreads a cell a sweep."""
    env = gym.make("FrozenLake8x8-v1", is_slippery=False)
    mdp, layout = TabularMDP.from_env(env), GridLayout.from_env(env)
    frames = command.value_iteration_frames(mdp, 0.9, 4)
    v = np.zeros(64)
    for v_k, _ in frames:
        v = (mdp.rewards + 0.9 * mdp.transitions @ v).max(axis=1)
        np.testing.assert_array_equal(v_k, v)
    # the cells within k moves of the goal (around the holes) have a value after k sweeps, the others none
    grid, distance, frontier = "".join(MAPS["8x8"]), {63: 0}, [63]
    while frontier:
        cell = frontier.pop(0)
        for d_row, d_col in FROZEN_LAKE_MOVES.values():
            row, col = cell // 8 + d_row, cell % 8 + d_col
            if 0 <= row < 8 and 0 <= col < 8 and grid[row * 8 + col] != "H" and row * 8 + col not in distance:
                distance[row * 8 + col] = distance[cell] + 1
                frontier.append(row * 8 + col)
    for k, (v_k, _) in enumerate(frames, start=1):
        assert set(np.flatnonzero(v_k > 0).tolist()) == {s for s, d in distance.items() if 0 < d <= k}
    figure = command.frames_figure(layout, frames, 0.9)
    panels = _map_axes(figure)
    assert [ax.get_title() for ax in panels] == ["sweep 1", "sweep 2", "sweep 3", "sweep 4"]
    for ax, (v_k, _) in zip(panels, frames, strict=True):
        assert all(text == f"{v_k[s]:.2f}" for s, (text, _) in value_texts(ax).items())


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    model = QLearning("TabularPolicy", make_vec_env("FrozenLake-v1", n_envs=1, seed=0), gamma=0.95, seed=0)
    model.learn(3000)
    path = tmp_path_factory.mktemp("model") / "qlearning.zip"
    model.save(path)
    return path, model.q_values(np.arange(16))


def test_command_model(tmp_path: Path, saved_model: tuple[Path, np.ndarray]) -> None:
    path, _ = saved_model
    model = ["--model", str(path), "--model-algo", "qlearning"]
    _run(["--env", "FrozenLake-v1", *model, "-o", str(tmp_path / "learned.png")])
    _run(["--env", "FrozenLake-v1", *model, "--exact", "-o", str(tmp_path / "both.png")])
    # (the zip's name without .zip, as SB3's load)
    _run(["--env", "FrozenLake-v1", "--model", str(path.with_suffix("")), "--model-algo", "QLearning", "--exact",
          "--algo", "policy-iteration", "-o", str(tmp_path / "both_pi.svg")])  # fmt: skip
    assert all((tmp_path / name).stat().st_size > 0 for name in ("learned.png", "both.png", "both_pi.svg"))


def test_command_model_algorithm(tmp_path: Path, saved_model: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture) -> None:
    """The tabular zips cannot tell their algorithm: the zoo's folders name it, else --model-algo."""
    path, _ = saved_model
    zoo = tmp_path / "logs" / "sarsa" / "FrozenLake-v1_1" / "FrozenLake-v1.zip"
    zoo.parent.mkdir(parents=True)
    zoo.write_bytes(path.read_bytes())
    command.run(PROG, ["--env", "FrozenLake-v1", "--model", str(zoo), "-o", str(tmp_path / "zoo.png")])
    assert (tmp_path / "zoo.png").is_file()
    with pytest.raises(SystemExit):
        _run(["--env", "FrozenLake-v1", "--model", str(path), "-o", str(tmp_path / "none.png")])
    err = capsys.readouterr().err
    assert "Cannot tell which algorithm saved" in err and "give --model-algo NAME" in err and err.count("\n") == 1


def test_comparison_figure(saved_model: tuple[Path, np.ndarray]) -> None:
    _, learned = saved_model
    layout = GridLayout.from_env("FrozenLake-v1")
    exact = value_iteration("FrozenLake-v1", gamma=0.95).q
    panels = _map_axes(command.comparison_figure(layout, learned, exact, "learned", "exact"))
    assert [ax.get_title() for ax in panels] == ["learned", "exact", "learned - exact"]
    difference = learned.max(axis=1) - exact.max(axis=1)
    for ax, values in zip(panels, (learned.max(axis=1), exact.max(axis=1), difference), strict=True):
        assert {s: text for s, (text, _) in value_texts(ax).items()} == {s: f"{values[s]:.2f}" for s in value_texts(ax)}
    assert arrows(panels[0], 4) == expected_arrows(learned, FROZEN_LAKE_MOVES, set(value_texts(panels[0])))
    assert arrows(panels[2], 4) == set()


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--env", "NoSuchEnv-v0"], "NoSuchEnv"),
        (["--env", "FrozenLake-v1", "--model", "missing.zip"], "no saved model 'missing.zip'"),
        (["--env", "Taxi-v4"], "Taxi-v4 is not a grid world"),
        (["--env", "CartPole-v1"], "CartPole-v1 is not a grid world"),
        (["--env", "FrozenLake-v1", "--iterations", "0"], "K >= 1, got 0"),
        (["--env", "FrozenLake-v1", "--iterations", "2", "--algo", "policy-iteration"], "--iterations"),
        (["--env", "FrozenLake-v1", "--exact"], "--exact compares a --model"),
        (["--env", "FrozenLake-v1", "--gamma", "2"], "gamma"),
        (["--env", "FrozenLake-v1", "--env-kwargs", "slippery"], "--env-kwargs"),
        (["--env", "FrozenLake-v1", "--bogus"], "unrecognized arguments: --bogus"),
        (["--iterations", "2"], "required: --env"),
    ],
)
def test_command_errors(argv: list[str], says: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    output = tmp_path / "map.png"
    with pytest.raises(SystemExit) as exit_info:
        _run([*argv, "-o", str(output)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{PROG}: error: ") and err.count("\n") == 1 and says in err, err
    assert not output.exists()


@pytest.mark.parametrize(
    ("output", "says"), [("map.gif", "a GIF shows the sweeps"), ("map.xyz", "unknown picture format '.xyz'")]
)
def test_command_output_errors(output: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _run(["--env", "FrozenLake-v1", "-o", str(tmp_path / output)])
    assert exit_info.value.code == 2 and says in capsys.readouterr().err


def test_command_module_imports_nothing_heavy() -> None:
    """--help stays fast: the module imports the standard library only, the rest inside run()."""
    tree = ast.parse(Path(command.__file__).read_text())
    top_level = [node for node in tree.body if isinstance(node, ast.Import | ast.ImportFrom)]
    names = {alias.name for node in top_level if isinstance(node, ast.Import) for alias in node.names}
    names |= {node.module for node in top_level if isinstance(node, ast.ImportFrom) and node.module}
    assert names <= {"argparse", "ast", "math", "pathlib", "typing"}, names
    assert isinstance(command.HELP, str) and "\n" not in command.HELP
    assert "--iterations" in command.make_parser(PROG).format_help()


# ---- the callback ---------------------------------------------------------------------------------------------------


def _qlearning(**kwargs) -> QLearning:
    return QLearning("TabularPolicy", make_vec_env("FrozenLake-v1", n_envs=2, seed=0), seed=0, **kwargs)


def test_callback_writes_pngs_every_n_calls(tmp_path: Path) -> None:
    model = _qlearning()
    callback = ValueMapCallback(every=100, folder=tmp_path / "maps")
    model.learn(1000, callback=callback)
    # every 100 calls of 2 envs: at 200, 400, ... timesteps
    names = sorted(path.name for path in (tmp_path / "maps").iterdir())
    assert names == [f"values_{steps:09d}.png" for steps in range(200, 1001, 200)]
    assert [path.name for path in callback.written] == names
    assert PILImage.open(tmp_path / "maps" / names[0]).format == "PNG"
    np.testing.assert_array_equal(callback.last_values, model.q_values(np.arange(16)))


def test_callback_records_to_tensorboard(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = _qlearning(tensorboard_log=str(tmp_path))
    model.learn(600, callback=ValueMapCallback(every=50), log_interval=1)
    (run,) = tmp_path.iterdir()
    events = EventAccumulator(str(run), size_guidance={"images": 0}).Reload()
    assert "values/map" in events.Tags()["images"]
    images = events.Images("values/map")
    assert images and images[0].width > 100 and images[0].height > 100


def test_callback_changes_no_training() -> None:
    # (one after the other: the tabular methods draw from numpy's global generator, seeded at construction)
    plain = _qlearning().learn(500)
    watched = _qlearning().learn(500, callback=ValueMapCallback(every=20))
    np.testing.assert_array_equal(plain.q_values(np.arange(16)), watched.q_values(np.arange(16)))


def test_callback_fqi_on_one_hot_observations(tmp_path: Path) -> None:
    env = make_vec_env("FrozenLake-v1", n_envs=1, seed=0, wrapper_class=OneHotObservation)
    model = FQI("MlpPolicy", env, learning_starts=0, train_freq=32, n_iterations=1, gradient_steps=4, batch_size=16,
                policy_kwargs=dict(net_arch=[16]), seed=0)  # fmt: skip
    callback = ValueMapCallback(every=32, folder=tmp_path)
    model.learn(64, callback=callback)
    assert len(callback.written) == 2
    # (FQI fits after the steps of its collection, the last map drawn before the last fit: draw it again)
    callback.log_map()
    assert callback.last_values is not None
    np.testing.assert_allclose(callback.last_values, model.q_values(np.eye(16, dtype=np.float32)), rtol=1e-6)


def test_callback_refuses() -> None:
    with pytest.raises(ValueError, match="every"):
        ValueMapCallback(every=0)
    model = QLearning("TabularPolicy", "Taxi-v4", seed=0)
    with pytest.raises(ValueError, match="Taxi-v4 is not a grid world"):
        model.learn(10, callback=ValueMapCallback(every=5))
    # Box observations that are not one-hot vectors
    env = make_vec_env("FrozenLake-v1", n_envs=1, seed=0, wrapper_class=gym.wrappers.FlattenObservation)
    fqi = FQI("MlpPolicy", env, learning_starts=0, train_freq=32, n_iterations=1, gradient_steps=1, batch_size=8, seed=0)
    with pytest.raises(ValueError, match="one-hot"):
        fqi.learn(10, callback=ValueMapCallback(every=5))
