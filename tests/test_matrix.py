"""
The end-to-end matrix of issue 19: every ``sb3-course`` command through the real entry point ``sb3_course.launcher.main``,
in-process (one cell runs the console script itself), x each of our algorithm families (REINFORCE, FQI with Discrete
actions, FQI with Box actions = CEM, the three tabular methods) and stock DQN / A2C, x the odd cases users hit: a
budget smaller than one rollout / collection round / evaluation interval, more envs than finished episodes, an env
without a time limit, Dict and image observations, one seed.

Each cell (id ``command-family-case``) either succeeds with sensible outputs (files written, numbers finite, the
expected number of evaluations) or fails with the one-line error (exit status 2, one stderr line
``sb3-course COMMAND: error: ...``). A cell that finds a defect is listed in :data:`DEFECTS` and marked
``xfail(strict=True)``: it turns into a failure once the defect is fixed, and its entry is then removed.

Tiny budgets and networks; each family is trained once (:func:`shared`, one build for all the xdist workers) and its
run is read by the cells of the other commands. ``compare`` trains its runs with the same ``sb3-course train`` command
line as in a subprocess, called in-process (:func:`in_process_runs`).
"""

import contextlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import traceback
import types
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any
from unittest import mock

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from gymnasium import spaces
from helpers.launcher import chdir, output, run_module
from test_tuning import postgres_url  # noqa: F401  # the module-scoped PostgreSQL server, started only if a cell asks

from sb3_course.compare import runs as compare_runs
from sb3_course.launcher import main

SCRIPT = Path(sys.executable).parent / "sb3-course"
# the evaluation bound of the cells on envs without a time limit (`--eval-max-episode-steps`)
EVAL_BOUND = 50


# ---- the defects the matrix found -----------------------------------------------------------------------------------

# cell id -> the defect it finds (what is wrong, with the command's last traceback line): xfail(strict) until fixed
DEFECTS: dict[str, str] = {}


def cells(ids: list[str], values: list[Any] | None = None) -> list[Any]:
    """:return: ``pytest.param`` s with those ids (the values default to the ids), xfail where :data:`DEFECTS` says"""
    return [
        pytest.param(
            *(value if isinstance(value, tuple) else (value,)),
            id=cell_id,
            marks=[pytest.mark.xfail(strict=True, reason=f"issue 19 matrix: {DEFECTS[cell_id]}")]
            if cell_id in DEFECTS
            else [],
        )
        for cell_id, value in zip(ids, values or ids, strict=True)
    ]


# ---- the envs of the odd cases --------------------------------------------------------------------------------------


class ChainEnv(gym.Env):
    """
    Positions 0 (start) ... 4 (goal, terminal), reward -1 a step: random actions reach the goal in about 20 steps, a
    greedy policy that always pushes left never does (without a time limit, its evaluation never ends).

    :param obs: ``box`` (the position in [0, 1]), ``dict`` (the position and its parity) or ``image`` (36x36x1, one
        lit row per position: the smallest image NatureCNN takes)
    :param actions: ``discrete`` (left, right) or ``box`` (one number: right when > 0)
    """

    LENGTH = 4

    def __init__(self, obs: str = "box", actions: str = "discrete") -> None:
        self.obs_kind = obs
        position = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space: spaces.Space = {
            "box": position,
            "dict": spaces.Dict({"position": position, "parity": spaces.Discrete(2)}),
            "image": spaces.Box(0, 255, shape=(36, 36, 1), dtype=np.uint8),
        }[obs]
        self.action_space: spaces.Space = spaces.Discrete(2) if actions == "discrete" else spaces.Box(-1.0, 1.0, shape=(1,))
        self.position = 0

    def _obs(self) -> Any:
        scaled = np.array([self.position / self.LENGTH], dtype=np.float32)
        if self.obs_kind == "dict":
            return {"position": scaled, "parity": self.position % 2}
        if self.obs_kind == "image":
            image = np.zeros((36, 36, 1), dtype=np.uint8)
            image[self.position * 8 : self.position * 8 + 4] = 255
            return image
        return scaled

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.position = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        right = float(np.asarray(action).ravel()[0]) > 0
        self.position = min(self.position + 1, self.LENGTH) if right else max(self.position - 1, 0)
        return self._obs(), -1.0, self.position == self.LENGTH, False, {}


# env ids of the odd cases: (observations, actions) -> id; the no-limit ones have no TimeLimit wrapper
CHAIN_ENVS: dict[tuple[str, str, bool], str] = {}
for _obs in ("box", "dict", "image"):
    for _actions in ("discrete", "box"):
        for _limited in (True, False):
            _id = f"MatrixChain{_obs.title()}{_actions.title()}{'' if _limited else 'NoLimit'}-v0"
            CHAIN_ENVS[(_obs, _actions, _limited)] = _id
            if _id not in gym.registry:
                # (an entry point by name: Minari stores the env's spec in a dataset)
                gym.register(_id, entry_point=f"{__name__}:ChainEnv", kwargs=dict(obs=_obs, actions=_actions),
                             max_episode_steps=20 if _limited else None)  # fmt: skip


# ---- the families ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Family:
    """
    One algorithm family of the matrix, tiny.

    :param name: its name in the cell ids
    :param algo: ``--algo``
    :param env: the env of its shipped hyperparameters (the base cells: shipped entry + ``-params``)
    :param params: the ``-params`` that make it tiny (Python values)
    :param n_timesteps: the base budget
    :param eval_freq: the base ``--eval-freq``
    :param actions: the action space of its chain envs (``discrete`` / ``box``)
    """

    name: str
    algo: str
    env: str
    params: dict[str, Any]
    n_timesteps: int = 200
    eval_freq: int = 100
    actions: str = "discrete"

    @property
    def tabular(self) -> bool:
        return self.algo in ("qlearning", "sarsa", "expected_sarsa")

    @property
    def off_policy(self) -> bool:
        return self.algo in ("fqi", "dqn")

    def net(self, **extra: Any) -> str:
        """:return: the ``policy_kwargs`` string of its tiny network, with ``extra`` keywords"""
        kwargs = {"net_arch": [8], **({"cem_population": 8, "cem_iterations": 1} if self.actions == "box" else {}), **extra}
        return f"dict({', '.join(f'{key}={value!r}' for key, value in kwargs.items())})"


def _params(**params: Any) -> list[str]:
    """:return: ``-params KEY:VALUE ...`` (repr of each value: strings quoted, as the zoo evaluates them)"""
    return ["-params", *(f"{key}:{value!r}" for key, value in params.items())] if params else []


_TABULAR = {"n_envs": 2}
FAMILIES: dict[str, Family] = {
    family.name: family
    for family in [
        Family("reinforce", "reinforce", "CartPole-v1", dict(n_envs=1, n_episodes=1, n_value_epochs=1)),
        Family(
            "fqi",
            "fqi",
            "CartPole-v1",
            dict(train_freq=100, n_iterations=1, gradient_steps=5, batch_size=16, buffer_size=1000),
        ),
        Family(
            "fqi_cem",
            "fqi",
            "Pendulum-v1",
            dict(train_freq=100, n_iterations=1, gradient_steps=5, batch_size=16, buffer_size=1000),
            200,
            200,
            "box",
        ),
        Family("qlearning", "qlearning", "FrozenLake-v1", _TABULAR),
        Family("sarsa", "sarsa", "FrozenLake-v1", _TABULAR),
        Family("expected_sarsa", "expected_sarsa", "FrozenLake-v1", _TABULAR),
        Family(
            "dqn",
            "dqn",
            "CartPole-v1",
            dict(
                learning_starts=50, buffer_size=1000, batch_size=16, train_freq=16, gradient_steps=1, target_update_interval=50
            ),
        ),
        Family("a2c", "a2c", "CartPole-v1", dict(n_envs=1, n_steps=8)),
    ]
}
NAMES = list(FAMILIES)


def tiny_params(family: Family, **overrides: Any) -> dict[str, Any]:
    """:return: the family's tiny ``-params`` (its network too) updated by ``overrides``"""
    params = dict(family.params)
    if not family.tabular:
        params["policy_kwargs"] = family.net()
    return {**params, **overrides}


# ---- running the launcher in-process --------------------------------------------------------------------------------


@dataclass
class Outcome:
    """What one ``sb3-course`` command did: its exit status and output."""

    code: int
    out: str
    err: str

    def __str__(self) -> str:
        return f"exit status {self.code}\n--- stdout (end)\n{self.out[-3000:]}\n--- stderr (end)\n{self.err[-3000:]}"


def run_cli(*args: str) -> Outcome:
    """
    ``sb3-course ARGS`` in-process: ``sb3_course.launcher.main(ARGS)``, its output captured. Any exception other than
    ``SystemExit`` (a traceback) goes through: the cell fails with it.

    :return: the exit status (0 when main returned) and the output
    """
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 1
            if isinstance(exit_.code, str):
                print(exit_.code, file=sys.stderr)
    return Outcome(code, out.getvalue(), err.getvalue())


def assert_ok(outcome: Outcome) -> None:
    assert outcome.code == 0, outcome


def assert_one_line_error(outcome: Outcome, command: str, *fragments: str) -> str:
    """
    The command failed as a user error: exit status 2, one stderr line ``sb3-course COMMAND: error: ...`` (the last),
    no traceback.

    :param fragments: what the line says
    :return: the line
    """
    assert outcome.code == 2, outcome
    lines = [line for line in outcome.err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"sb3-course {command}: error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], outcome
    assert "Traceback" not in outcome.err, outcome
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


class Hung(BaseException):
    """A cell still running after its time limit (not an ``Exception``: nothing on the way catches it)."""


@contextlib.contextmanager
def time_limit(seconds: int) -> Iterator[None]:
    """Raise :class:`Hung` in the block after ``seconds`` (a loop that never ends becomes a failure)."""

    def stop(signum: int, frame: Any) -> None:
        raise Hung(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, stop)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _train_in_process(command: list[str], log: Any) -> int:
    """
    Compare's ``python -m sb3_course train ...`` as ``main(["train", ...])`` in this process, its output in ``log``.

    :return: the exit status the process would have had
    """
    assert command[1:3] == ["-m", "sb3_course"], command
    with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        try:
            main(command[3:])
        except SystemExit as exit_:
            return exit_.code if isinstance(exit_.code, int) else 1
        except Exception:
            traceback.print_exc()  # as the process would, into the run's train.log
            return 1
    return 0


class _InProcessPopen:
    """``subprocess.Popen`` of one compare run: the training runs in this process when it is waited for."""

    def __init__(self, command: list[str], stdout: Any = None, **kwargs: Any) -> None:
        self.command, self.log = command, stdout
        self.pid = os.getpid()
        self.returncode: int | None = None

    def __enter__(self) -> "_InProcessPopen":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        pass

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            self.returncode = _train_in_process(self.command, self.log)
        return self.returncode

    def poll(self) -> int:
        return self.wait()

    def kill(self) -> None:
        pass


def _in_process_run(command: list[str], stdout: Any = None, **kwargs: Any) -> subprocess.CompletedProcess:
    return subprocess.CompletedProcess(command, _train_in_process(command, stdout))


@contextlib.contextmanager
def in_process_runs() -> Iterator[None]:
    """Compare's runs call ``sb3_course.launcher.main`` with their command line instead of starting a Python process."""
    fake = types.SimpleNamespace(Popen=_InProcessPopen, run=_in_process_run, STDOUT=subprocess.STDOUT)
    with mock.patch.object(compare_runs, "subprocess", fake):
        yield


# ---- builds shared by the cells (and by the xdist workers) ----------------------------------------------------------

Build = Callable[[Path], Outcome]


@pytest.fixture(scope="session")
def shared(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, Build], tuple[Path, Outcome]]:
    """
    :return: ``get(name, build)``: runs ``build(folder)`` once per session (under xdist: once for all the workers, in
        the parent of their temporary folders), then returns its folder and outcome
    """
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = tmp_path_factory.mktemp("matrix")
    else:
        root = tmp_path_factory.getbasetemp().parent / "matrix"
        root.mkdir(exist_ok=True)
    from filelock import FileLock

    def get(name: str, build: Build) -> tuple[Path, Outcome]:
        folder = root / name
        done = folder / "outcome.json"
        with FileLock(f"{folder}.lock"):
            if not done.is_file():
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir(parents=True)
                with chdir(folder), mock.patch.dict(os.environ, MINARI_DATASETS_PATH=str(root / "minari")):
                    try:
                        outcome = build(folder)
                    except (Exception, Hung):
                        # a traceback: every cell that reads the build fails with it (and none builds it again)
                        outcome = Outcome(-1, "", traceback.format_exc())
                done.write_text(json.dumps(asdict(outcome)))
        return folder, Outcome(**json.loads(done.read_text()))

    get.root = root  # type: ignore[attr-defined]
    return get


@pytest.fixture(autouse=True)
def _cell(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every cell in its own folder, with its own Minari datasets, headless; figures closed afterwards."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    yield
    from matplotlib import pyplot as plt

    plt.close("all")


# ---- what a training run wrote --------------------------------------------------------------------------------------


@dataclass
class Train:
    """One ``sb3-course train`` command of a cell."""

    family: Family
    env: str
    n_timesteps: int
    eval_freq: int
    eval_episodes: int = 2
    params: dict[str, Any] = field(default_factory=dict)
    extra: tuple[str, ...] = ()

    @property
    def n_envs(self) -> int:
        return int(self.params.get("n_envs", 1))

    def args(self, folder: Path) -> list[str]:
        return [
            "train", "--algo", self.family.algo, "--env", self.env, "-n", str(self.n_timesteps), "--seed", "0",
            "--eval-freq", str(self.eval_freq), "--eval-episodes", str(self.eval_episodes), "--num-threads", "1",
            "-f", str(folder), *self.extra, *_params(**self.params),
        ]  # fmt: skip


def base_train(family: Family) -> Train:
    """The family's base run: its shipped entry made tiny (off-policy ones keep their replay buffer)."""
    extra = ("--save-replay-buffer",) if family.off_policy else ()
    return Train(family, family.env, family.n_timesteps, family.eval_freq, params=tiny_params(family), extra=extra)


def run_folder(logs: Path, algo: str, env: str) -> Path:
    return logs / algo / f"{env}_1"


def zip_data(path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(path) as archive:
        return json.loads(archive.read("data"))


def assert_trained(logs: Path, train: Train, expect_evaluations: bool = True) -> dict[str, Any]:
    """
    The run wrote its model, its config and, if the budget allowed, one evaluation every ``eval_freq`` steps (the
    zoo's ``eval_freq // n_envs`` calls), each of ``eval_episodes`` finite returns.

    :return: the model's saved data
    """
    folder = run_folder(logs, train.family.algo, train.env)
    data = zip_data(folder / f"{train.env}.zip")
    assert data["num_timesteps"] >= train.n_timesteps
    assert (folder / train.env / "config.yml").is_file()
    calls = max(train.eval_freq // train.n_envs, 1)
    expected = (data["num_timesteps"] // train.n_envs) // calls
    evaluations = folder / "evaluations.npz"
    if expected == 0:
        assert not expect_evaluations, f"no evaluation in {data['num_timesteps']} steps"
        assert not evaluations.exists()
        return data
    with np.load(evaluations) as saved:
        assert len(saved["timesteps"]) == expected, (saved["timesteps"], data["num_timesteps"])
        assert saved["results"].shape == (expected, train.eval_episodes)
        assert np.isfinite(saved["results"]).all()
        assert (saved["ep_lengths"] > 0).all()
    return data


def monitor_episodes(folder: Path) -> list[int]:
    """:return: the number of training episodes of each env's monitor file"""
    return [len(path.read_text().splitlines()) - 2 for path in sorted(folder.glob("*.monitor.csv"))]


# ---- train: the base run of each family, and the odd cases ----------------------------------------------------------


def trained(shared: Callable[[str, Build], tuple[Path, Outcome]], family: Family) -> tuple[Path, Outcome]:
    """:return: the logs folder of the family's base run (trained once) and its outcome"""
    train = base_train(family)
    return shared(f"run-{family.name}", lambda folder: run_cli(*train.args(folder / "logs")))


@pytest.mark.parametrize("name", cells([f"train-{name}-tiny" for name in NAMES], NAMES))
def test_train(name: str, shared: Any) -> None:
    family = FAMILIES[name]
    folder, outcome = trained(shared, family)
    assert_ok(outcome)
    assert_trained(folder / "logs", base_train(family))
    if family.off_policy:
        assert (run_folder(folder / "logs", family.algo, family.env) / "replay_buffer.pkl").is_file()


# the budget under one rollout: (-params, -n) per family
UNDER_ONE_ROLLOUT: dict[str, tuple[dict[str, Any], int]] = {
    "reinforce": (dict(n_episodes=2), 5),  # two whole episodes, CartPole's last more than 5 steps
    "fqi": ({}, 30),  # one collection round: train_freq=100
    "fqi_cem": ({}, 50),  # train_freq=100
    "qlearning": (dict(n_envs=8), 4),  # one step of 8 envs
    "sarsa": (dict(n_envs=8), 4),
    "expected_sarsa": (dict(n_envs=8), 4),
    "dqn": ({}, 8),  # train_freq=16, learning_starts=50
    "a2c": (dict(n_steps=16), 4),
}


def _odd_train(family: Family, case: str) -> Train:
    """The ``train`` command of one odd case for one family."""
    params = tiny_params(family)
    if case == "budget_under_rollout":
        rollout, budget = UNDER_ONE_ROLLOUT[family.name]
        return Train(family, family.env, budget, budget, 1, {**params, **rollout})
    if case == "budget_under_eval":
        return Train(family, family.env, family.n_timesteps, 10 * family.n_timesteps, params=params)
    if case == "more_envs_than_episodes":
        # 4 steps per env (tabular: 1 step of 8 envs): no CartPole, Pendulum or FrozenLake episode ends that soon
        n_envs = 8 if family.tabular else 4
        params.update(n_envs=n_envs)
        params.update({"fqi": dict(train_freq=4), "dqn": dict(train_freq=4, learning_starts=0), "a2c": dict(n_steps=4)}
                      .get(family.algo, {}))  # fmt: skip
        budget = n_envs * (1 if family.tabular else 4)
        return Train(family, family.env, budget, budget, 1, params)
    extra: tuple[str, ...] = ()
    if case == "no_time_limit":
        extra = ("--eval-max-episode-steps", str(EVAL_BOUND))
    if family.tabular:
        if case == "no_time_limit":
            return Train(family, "CliffWalking-v1", 100, 50, 1, dict(n_envs=1), extra)
        # (Dict and image observations: the tabular methods refuse them)
        obs = "dict" if case == "dict_obs" else "image"
        return Train(family, CHAIN_ENVS[(obs, "discrete", True)], 100, 50, 1, dict(params, policy="TabularPolicy"))
    obs = {"no_time_limit": "box", "dict_obs": "dict", "image_obs": "image"}[case]
    env = CHAIN_ENVS[(obs, family.actions, case != "no_time_limit")]
    policy = {"box": "MlpPolicy", "dict": "MultiInputPolicy", "image": "CnnPolicy"}[obs]
    if obs == "image":
        params["policy_kwargs"] = family.net(features_extractor_kwargs=dict(features_dim=8))
    params.update(policy=policy, **{"fqi": dict(train_freq=50), "dqn": dict(learning_starts=20)}.get(family.algo, {}))
    return Train(family, env, 100, 50, 1, params, extra)


ODD_CASES = ["budget_under_rollout", "budget_under_eval", "more_envs_than_episodes", "no_time_limit", "dict_obs", "image_obs"]
ODD_CELLS = [(name, case) for case in ODD_CASES for name in NAMES]


def _conf_file(train: Train, folder: Path) -> list[str]:
    """A conf file with the cell's entry for the chain envs (no family ships one); none for a shipped env."""
    if not train.env.startswith("MatrixChain"):
        return []
    entry = {"n_timesteps": train.n_timesteps, "policy": train.params.get("policy", "MlpPolicy")}
    entry.update({key: value for key, value in train.params.items() if key != "policy"})
    path = folder / "conf.yml"
    path.write_text(yaml.safe_dump({train.env: entry}))
    return ["--conf-file", str(path)]


def odd_run(shared: Any, family: Family, case: str) -> tuple[Path, Outcome]:
    """:return: the logs folder of the family's run of an odd case (trained once) and its outcome"""
    train = _odd_train(family, case)

    def build(folder: Path) -> Outcome:
        with time_limit(60):
            return run_cli(*train.args(folder / "logs"), *_conf_file(train, folder))

    folder, outcome = shared(f"run-{family.name}-{case}", build)
    return folder / "logs", outcome


@pytest.mark.parametrize(
    ("name", "case"),
    cells([f"train-{name}-{case}" for name, case in ODD_CELLS], ODD_CELLS),  # type: ignore[arg-type]
)
def test_train_odd_case(name: str, case: str, shared: Any) -> None:
    family = FAMILIES[name]
    train = _odd_train(family, case)
    logs, outcome = odd_run(shared, family, case)
    if family.tabular and case in ("dict_obs", "image_obs"):
        assert_one_line_error(outcome, "train", "does not support the observation space", "supported observation spaces")
        return
    assert_ok(outcome)
    data = assert_trained(logs, train, expect_evaluations=case != "budget_under_eval")
    folder = run_folder(logs, family.algo, train.env)
    if case == "budget_under_eval":
        assert not (folder / "evaluations.npz").exists()
    if case == "more_envs_than_episodes":
        episodes = monitor_episodes(folder)
        assert len(episodes) == train.n_envs
        assert sum(episodes) < train.n_envs, episodes
    if case == "no_time_limit":
        with np.load(folder / "evaluations.npz") as saved:
            assert (saved["ep_lengths"] <= EVAL_BOUND).all(), saved["ep_lengths"]
    assert data["num_timesteps"] >= train.n_timesteps


# ---- enjoy, record-video, plot-train, all-plots on each family's run ------------------------------------------------


@pytest.mark.parametrize("name", cells([f"enjoy-{name}-tiny" for name in NAMES], NAMES))
def test_enjoy(name: str, shared: Any) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    # enough steps for an episode to end (CartPole's tiny policies fall within 500 steps; the other envs' limits)
    steps = {"CartPole-v1": 500, "Pendulum-v1": 201, "FrozenLake-v1": 101}[family.env]
    outcome = run_cli("enjoy", "--algo", family.algo, "--env", family.env, "-f", str(folder / "logs"), "--no-render",
                      "-n", str(steps), "--exp-id", "1")  # fmt: skip
    assert_ok(outcome)
    (line,) = [line for line in outcome.out.splitlines() if line.startswith("Mean reward:")]
    assert np.isfinite(float(line.split()[2]))


SPACE_CELLS = [(name, case) for case in ("dict_obs", "image_obs") for name in NAMES if not FAMILIES[name].tabular]


@pytest.mark.parametrize(
    ("name", "case"),
    cells([f"enjoy-{name}-{case}" for name, case in SPACE_CELLS], SPACE_CELLS),  # type: ignore[arg-type]
)
def test_enjoy_spaces(name: str, case: str, shared: Any) -> None:
    family = FAMILIES[name]
    logs, outcome = odd_run(shared, family, case)
    assert_ok(outcome)
    env = _odd_train(family, case).env
    outcome = run_cli("enjoy", "--algo", family.algo, "--env", env, "-f", str(logs), "--no-render", "-n", "50")
    assert_ok(outcome)
    (line,) = [line for line in outcome.out.splitlines() if line.startswith("Mean reward:")]
    assert np.isfinite(float(line.split()[2]))


@pytest.mark.parametrize("name", cells([f"record-video-{name}-tiny" for name in NAMES], NAMES))
def test_record_video(name: str, shared: Any, tmp_path: Path) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    outcome = run_cli("record-video", "--algo", family.algo, "--env", family.env, "-f", str(folder / "logs"), "-n", "5",
                      "--exp-id", "1", "-o", str(tmp_path / "videos"))  # fmt: skip
    assert_ok(outcome)
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert video.stat().st_size > 0


PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", cells([f"plot-train-{name}-tiny" for name in NAMES], NAMES))
def test_plot_train(name: str, shared: Any, tmp_path: Path) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    figure = tmp_path / "curve.png"
    outcome = run_cli("plot-train", "--algo", family.algo, "--env", family.env, "-f", str(folder / "logs"),
                      "-w", "2", "-o", str(figure))  # fmt: skip
    assert_ok(outcome)
    assert figure.read_bytes()[:8] == PNG


@pytest.mark.parametrize("name", cells([f"all-plots-{name}-tiny" for name in NAMES], NAMES))
def test_all_plots(name: str, shared: Any, tmp_path: Path) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    outcome = run_cli("all-plots", "-a", family.algo, "-e", family.env, "-f", str(folder / "logs"), "-o",
                      str(tmp_path / "results"), "--no-display")  # fmt: skip
    assert_ok(outcome)
    # the markdown table: a row for the env
    assert any(line.startswith(f"|{family.env}") for line in outcome.out.splitlines()), outcome
    assert (tmp_path / "results.pkl").is_file()


@pytest.mark.parametrize("case", cells(["all-plots-reinforce-one_eval_episode"]))
def test_all_plots_one_episode(case: str, shared: Any, tmp_path: Path) -> None:
    # one run (one seed), evaluated with one episode: the table has one number per evaluation
    family = FAMILIES["reinforce"]
    train = replace(base_train(family), eval_episodes=1)
    folder, outcome = shared("run-reinforce-one_episode", lambda folder: run_cli(*train.args(folder / "logs")))
    assert_ok(outcome)
    outcome = run_cli("all-plots", "-a", "reinforce", "-e", family.env, "-f", str(folder / "logs"), "-o",
                      str(tmp_path / "results"), "--no-display")  # fmt: skip
    assert_ok(outcome)
    assert (tmp_path / "results.pkl").is_file()


@pytest.mark.parametrize("case", cells(["plot-from-file-reinforce-one_seed"]))
def test_plot_from_file_one_seed(case: str, shared: Any, tmp_path: Path) -> None:
    family = FAMILIES["reinforce"]
    folder, _ = trained(shared, family)
    results = tmp_path / "results"
    assert_ok(run_cli("all-plots", "-a", "reinforce", "-e", family.env, "-f", str(folder / "logs"), "-o", str(results),
                      "--no-display"))  # fmt: skip
    outcome = run_cli("plot-from-file", "-i", str(results), "-o", str(tmp_path / "figure"), "--format", "png")
    assert_ok(outcome)
    # (the zoo saves to the -o path as given)
    assert (tmp_path / "figure").read_bytes()[:8] == PNG


# ---- collect, convert-buffer, evaluate-offline ----------------------------------------------------------------------

RANDOM_ENVS = {
    "cartpole": "CartPole-v1",
    "pendulum": "Pendulum-v1",
    "frozenlake": "FrozenLake-v1",
    "dict_obs": CHAIN_ENVS[("dict", "discrete", True)],
    "image_obs": CHAIN_ENVS[("image", "discrete", True)],
}


def _dataset(dataset_id: str) -> Any:
    import minari

    return minari.load_dataset(dataset_id)


@pytest.mark.parametrize("env_name", cells([f"collect-random-{name}" for name in RANDOM_ENVS], list(RANDOM_ENVS)))
def test_collect_random(env_name: str) -> None:
    dataset_id = f"matrix/random-{env_name.replace('_', '-')}-v0"
    outcome = run_cli("collect", "--env", RANDOM_ENVS[env_name], "--random", "--n-steps", "60", "--dataset-id", dataset_id)
    assert_ok(outcome)
    assert "Recorded 60 steps" in outcome.out
    dataset = _dataset(dataset_id)
    assert dataset.total_steps == 60
    if env_name == "image_obs":
        # stored as the env made them (rows of 0 or 255), not through a lossy encoding
        for episode in dataset.iterate_episodes():
            assert set(np.unique(episode.observations)) <= {0, 255}


@pytest.mark.parametrize("name", cells([f"collect-{name}-model" for name in NAMES], NAMES))
def test_collect_model(name: str, shared: Any) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    model = run_folder(folder / "logs", family.algo, family.env) / f"{family.env}.zip"
    dataset_id = f"matrix/{name.replace('_', '-')}-v0"
    outcome = run_cli("collect", "--env", family.env, "--model", str(model), "--algo", family.algo, "--n-steps", "40",
                      "--dataset-id", dataset_id, "--device", "cpu")  # fmt: skip
    assert_ok(outcome)
    assert "Recorded 40 steps" in outcome.out
    dataset = _dataset(dataset_id)
    assert dataset.total_steps == 40
    assert all(np.isfinite(episode.rewards).all() for episode in dataset.iterate_episodes())


@pytest.mark.parametrize("case", cells(["collect-fqi-dict_obs"]))
def test_collect_dict_model(case: str, shared: Any) -> None:
    family = FAMILIES["fqi"]
    logs, outcome = odd_run(shared, family, "dict_obs")
    assert_ok(outcome)
    env = _odd_train(family, "dict_obs").env
    model = run_folder(logs, "fqi", env) / f"{env}.zip"
    outcome = run_cli("collect", "--env", env, "--model", str(model), "--algo", "fqi", "--n-steps", "40", "--dataset-id",
                      "matrix/fqi-dict-v0", "--device", "cpu")  # fmt: skip
    assert_ok(outcome)
    assert _dataset("matrix/fqi-dict-v0").total_steps == 40


@pytest.mark.parametrize("name", cells([f"convert-buffer-{name}-tiny" for name in NAMES], NAMES))
def test_convert_buffer(name: str, shared: Any) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    buffer = run_folder(folder / "logs", family.algo, family.env) / "replay_buffer.pkl"
    dataset_id = f"matrix/buffer-{name.replace('_', '-')}-v0"
    outcome = run_cli("convert-buffer", str(buffer), "--dataset-id", dataset_id, "--env", family.env)
    if not family.off_policy:
        # an on-policy or tabular run keeps no replay buffer
        assert_one_line_error(outcome, "convert-buffer", "replay_buffer.pkl")
        return
    assert_ok(outcome)
    data = zip_data(buffer.with_name(f"{family.env}.zip"))
    # every transition the run stored (its buffer is larger than the run)
    assert f"Converted {data['num_timesteps']} transitions" in outcome.out
    assert _dataset(dataset_id).total_steps == data["num_timesteps"]


def datasets(shared: Any) -> Path:
    """:return: the shared Minari folder holding ``matrix/random-<env>-v0`` (60 random steps) for the families' envs"""

    def build(folder: Path) -> Outcome:
        outcomes = [
            run_cli(
                "collect",
                "--env",
                env,
                "--random",
                "--n-steps",
                "60",
                "--dataset-id",
                f"matrix/random-{name.replace('_', '-')}-v0",
            )
            for name, env in RANDOM_ENVS.items()
            if name != "image_obs"
        ]
        return next((outcome for outcome in outcomes if outcome.code != 0), outcomes[-1])

    _, outcome = shared("datasets", build)
    assert_ok(outcome)
    return shared.root / "minari"


FQE_TINY = ["--n-iterations", "2", "--gradient-steps", "2", "--batch-size", "16", "--net-arch", "8", "--device", "cpu"]
ENV_NAMES = {"CartPole-v1": "cartpole", "Pendulum-v1": "pendulum", "FrozenLake-v1": "frozenlake"}


@pytest.mark.parametrize("name", cells([f"evaluate-offline-{name}-tiny" for name in NAMES], NAMES))
def test_evaluate_offline(name: str, shared: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets(shared)))
    model = run_folder(folder / "logs", family.algo, family.env) / f"{family.env}.zip"
    outcome = run_cli("evaluate-offline", "--algo", family.algo, "--model", str(model), "--dataset",
                      f"matrix/random-{ENV_NAMES[family.env]}-v0", "--env", family.env, "--eval-episodes", "1",
                      *FQE_TINY)  # fmt: skip
    assert_ok(outcome)
    # the FQE estimate and the Monte-Carlo return, each with its CI: finite, each within its interval
    (line,) = [line for line in outcome.out.splitlines() if line.startswith(f"{model}: FQE ")]
    interval = r"(\S+) \[(\S+), (\S+)\]"
    match = re.search(f"FQE {interval} over .* Monte-Carlo {interval} over 1 episodes", line)
    assert match is not None, line
    fqe, low, high, mc, mc_low, mc_high = (float(value) for value in match.groups())
    assert np.isfinite([fqe, low, high, mc, mc_low, mc_high]).all() and low <= fqe <= high and mc_low <= mc <= mc_high


@pytest.mark.parametrize("case", cells(["evaluate-offline-fqi-dict_obs"]))
def test_evaluate_offline_dict(case: str, shared: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    family = FAMILIES["fqi"]
    logs, outcome = odd_run(shared, family, "dict_obs")
    assert_ok(outcome)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets(shared)))
    env = _odd_train(family, "dict_obs").env
    model = run_folder(logs, "fqi", env) / f"{env}.zip"
    outcome = run_cli("evaluate-offline", "--algo", "fqi", "--model", str(model), "--dataset", "matrix/random-dict-obs-v0",
                      "--env", env, "--eval-episodes", "1", *FQE_TINY)  # fmt: skip
    assert_ok(outcome)
    assert f"{model}: FQE " in outcome.out


@pytest.mark.parametrize("case", cells(["evaluate-offline-reinforce-two_models"]))
def test_evaluate_offline_two_models(case: str, shared: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    family = FAMILIES["reinforce"]
    folder, _ = trained(shared, family)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets(shared)))
    model = str(run_folder(folder / "logs", family.algo, family.env) / f"{family.env}.zip")
    outcome = run_cli("evaluate-offline", "--algo", "reinforce", "--model", model, model, "--dataset",
                      "matrix/random-cartpole-v0", "--env", family.env, "--eval-episodes", "1", *FQE_TINY)  # fmt: skip
    assert_ok(outcome)
    assert f"Ranking by FQE (best first): {model}, {model}" in outcome.out
    # the same model twice: the same estimates, a rank correlation that is undefined, and said so
    assert "undefined (tied values)" in outcome.out


# ---- train -optimize with each storage form, train -i --resume ------------------------------------------------------

# (family, storage form, --seed): every family once, every storage form several times; the seeds are ones whose
# first trial samples a small network and few gradient steps (FQI's sampled round runs whatever the budget)
OPTIMIZE_CELLS = [
    ("reinforce", "in_memory", 5),
    ("reinforce", "journal", 10),
    ("reinforce", "postgresql", 10),
    ("fqi", "journal", 191),
    ("fqi_cem", "in_memory", 15),
    ("qlearning", "sqlite", 0),
    ("sarsa", "journal", 0),
    ("expected_sarsa", "in_memory", 0),
    ("dqn", "journal", 0),
    ("a2c", "sqlite", 15),
]


@pytest.mark.parametrize(
    ("name", "storage", "seed"),
    cells([f"optimize-{name}-{storage}" for name, storage, _ in OPTIMIZE_CELLS], OPTIMIZE_CELLS),  # type: ignore[arg-type]
)
def test_optimize(name: str, storage: str, seed: int, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    family = FAMILIES[name]
    url = {
        "in_memory": None,
        "journal": str(tmp_path / "study.log"),
        "sqlite": f"sqlite:///{tmp_path / 'study.db'}",
        "postgresql": request.getfixturevalue("postgres_url") if storage == "postgresql" else None,
    }[storage]
    study_name = f"matrix-{name}-{storage}"
    outcome = run_cli(
        "train", "--algo", family.algo, "--env", family.env, "-optimize", "--n-trials", "1", "-n", "100",
        "--n-evaluations", "1", "--eval-episodes", "1", "--n-jobs", "1", "--sampler", "random", "--pruner", "none",
        "--no-optim-plots", "--num-threads", "1", "--seed", str(seed), "-f", str(tmp_path / "logs"),
        "--study-name", study_name, *([] if url is None else ["--storage", url]),
    )  # fmt: skip
    assert_ok(outcome)
    assert "Number of finished trials:  1" in outcome.out
    (report,) = (tmp_path / "logs" / family.algo).glob(f"report_{family.env}_1-trials-100-random-none_*.csv")
    import pandas as pd

    rows = pd.read_csv(report)
    assert list(rows["state"]) == ["COMPLETE"] and np.isfinite(rows["value"]).all()
    if url is not None:
        if storage == "journal":
            from optuna.storages.journal import JournalFileBackend

            url_or_storage: Any = optuna.storages.JournalStorage(JournalFileBackend(url))
        else:
            url_or_storage = url
        study = optuna.load_study(study_name=study_name, storage=url_or_storage)
        assert [trial.state.name for trial in study.trials] == ["COMPLETE"]


@pytest.mark.parametrize("name", cells([f"resume-{name}-tiny" for name in NAMES], NAMES))
def test_resume(name: str, shared: Any, tmp_path: Path) -> None:
    family = FAMILIES[name]
    folder, _ = trained(shared, family)
    base = base_train(family)
    shutil.copytree(folder / "logs", tmp_path / "logs")
    run = run_folder(tmp_path / "logs", family.algo, family.env)
    before = zip_data(run / f"{family.env}.zip")["num_timesteps"]
    with np.load(run / "evaluations.npz") as saved:
        n_evaluations = len(saved["timesteps"])
    more = family.n_timesteps
    outcome = run_cli(*replace(base, n_timesteps=more, extra=()).args(tmp_path / "logs"), "-i",
                      str(run / f"{family.env}.zip"), "--resume")  # fmt: skip
    assert_ok(outcome)
    assert f"Resuming at num_timesteps={before} for {more} more steps" in outcome.out
    # the same folder, the steps and evaluations continued
    assert not run.with_name(f"{family.env}_2").exists()
    after = zip_data(run / f"{family.env}.zip")["num_timesteps"]
    assert after >= before + more
    with np.load(run / "evaluations.npz") as saved:
        timesteps = saved["timesteps"]
        assert len(timesteps) > n_evaluations and (np.diff(timesteps) > 0).all() and timesteps[-1] <= after
        assert np.isfinite(saved["results"]).all()


# ---- compare: a real tiny run (one seed, more envs than finished episodes), then --from-logs --check ----------------

# compare passes the same arguments to every run: the families that share their tiny -params compare together. The
# runs have 4 envs of 4 steps each (FrozenLake: 8 envs of 1 step): no env finishes a training episode, but FQI and
# DQN, whose first round (train_freq steps per env) runs past the budget.
COMPARE_GROUPS: dict[str, tuple[list[str], str, dict[str, Any]]] = {
    "cartpole_pg": (["reinforce", "a2c"], "CartPole-v1", dict(n_envs=4, policy_kwargs="dict(net_arch=[8])")),
    "cartpole_q": (
        ["fqi", "dqn"],
        "CartPole-v1",
        dict(n_envs=4, train_freq=4, gradient_steps=5, batch_size=16, buffer_size=1000, policy_kwargs="dict(net_arch=[8])"),
    ),
    "pendulum": (["fqi_cem"], "Pendulum-v1", tiny_params(FAMILIES["fqi_cem"], n_envs=4, train_freq=4)),
    "frozenlake": (["qlearning", "sarsa", "expected_sarsa"], "FrozenLake-v1", dict(n_envs=8)),
}
GROUP_OF = {name: group for group, (names, _, _) in COMPARE_GROUPS.items() for name in names}
# (Pendulum-v1's spec has no reward_threshold)
THRESHOLDS = {"pendulum": ["--threshold", "Pendulum-v1=-200"]}


def compared(shared: Any, group: str) -> tuple[Path, Outcome]:
    """:return: the ``--out`` folder of the group's comparison (run once) and its outcome"""
    names, env, params = COMPARE_GROUPS[group]
    budget = str(params["n_envs"] * (1 if group == "frozenlake" else 4))
    algos = list(dict.fromkeys(FAMILIES[name].algo for name in names))

    def build(folder: Path) -> Outcome:
        with in_process_runs():
            return run_cli(
                "compare", "--envs", env, "--algos", *algos, "--seeds", "1", "-n", budget, "--eval-freq", budget,
                "--eval-episodes", "2", "--jobs", "1", "--bootstrap-reps", "50", "--out", str(folder / "out"),
                *THRESHOLDS.get(group, []), *_params(**params),
            )  # fmt: skip

    return shared(f"compare-{group}", build)


def assert_compared(out: Path, family: Family, env: str) -> dict[str, Any]:
    """The family's run is in the report, with its evaluations, finite; the report's files are written."""
    for name in ("compare.md", "compare.json", "curves.png", "profile.png"):
        assert (out / name).is_file(), name
    data = json.loads((out / "compare.json").read_text())
    assert data["failed"] == []
    (run,) = [run for run in data["runs"] if run["algo"] == family.algo and run["env"] == env]
    assert np.isfinite(run["evaluations"]["results"]).all() and run["evaluations"]["timesteps"]
    block = data["summary"]["envs"][env]["algos"][family.algo]
    assert np.isfinite(block["final_return"]["iqm"])
    return data


@pytest.mark.parametrize("name", cells([f"compare-{name}-short_run" for name in NAMES], NAMES))
def test_compare_short_run(name: str, shared: Any) -> None:
    family, group = FAMILIES[name], GROUP_OF[name]
    folder, outcome = compared(shared, group)
    assert_ok(outcome)
    assert_compared(folder / "out", family, COMPARE_GROUPS[group][1])


@pytest.mark.parametrize("name", cells([f"compare-{name}-from_logs_check" for name in NAMES], NAMES))
def test_compare_from_logs_check(name: str, shared: Any) -> None:
    family, group = FAMILIES[name], GROUP_OF[name]
    folder, outcome = compared(shared, group)
    assert_ok(outcome)
    reference = folder / "out" / "compare.json"

    def build(again: Path) -> Outcome:
        return run_cli("compare", "--from-logs", str(folder / "out" / "runs"), "--out", str(again / "out"), "--check",
                       str(reference), "--bootstrap-reps", "50", *THRESHOLDS.get(group, []))  # fmt: skip

    again, outcome = shared(f"compare-{group}-from_logs", build)
    assert_ok(outcome)
    env = COMPARE_GROUPS[group][1]
    data = assert_compared(again / "out", family, env)
    # the final returns of the comparison that trained them, and no IQM below its own CI
    (row,) = [row for row in data["check"]["rows"] if row["algo"] == family.algo and row["env"] == env]
    assert not row["dropped"]
    trained_block = json.loads(reference.read_text())["summary"]["envs"][env]["algos"][family.algo]
    assert data["summary"]["envs"][env]["algos"][family.algo]["final_return"]["iqm"] == trained_block["final_return"]["iqm"]


@pytest.mark.parametrize("case", cells(["compare-reinforce-budget_under_eval"]))
def test_compare_budget_under_eval(case: str, tmp_path: Path) -> None:
    # no evaluation in the budget: the run is reported as failed, with the hint
    with in_process_runs():
        outcome = run_cli("compare", "--envs", "CartPole-v1", "--algos", "reinforce", "--seeds", "1", "-n", "50",
                          "--eval-freq", "1000", "--jobs", "1", "--bootstrap-reps", "50", "--out", str(tmp_path / "out"),
                          *_params(**tiny_params(FAMILIES["reinforce"])))  # fmt: skip
    assert outcome.code == 1, outcome
    assert "sb3-course compare: 1 of 1 runs failed" in outcome.err.splitlines()[-1]
    assert "is --eval-freq > -n?" in (tmp_path / "out" / "compare.md").read_text()


# ---- the console script itself (subprocesses) -----------------------------------------------------------------------


def _script() -> list[str]:
    if not SCRIPT.is_file():
        pytest.skip(f"console script not installed next to {sys.executable}")
    return [str(SCRIPT)]


@pytest.mark.parametrize("case", cells(["script-qlearning-box_obs"]))
def test_console_script_one_line_error(case: str, tmp_path: Path) -> None:
    proc = run_module("train", "--algo", "qlearning", "--env", "CartPole-v1", "-n", "10", "-f", str(tmp_path / "logs"),
                      cwd=tmp_path, command=_script())  # fmt: skip
    assert_one_line_error(Outcome(proc.returncode, proc.stdout, proc.stderr), "train", "QLearning does not support")
    # the whole of stderr is that line
    assert len(proc.stderr.strip().splitlines()) == 1, output(proc)
