"""
Property-based tests (Hypothesis) of the launcher's checks (issue 19, section 2):

- the hyperparameter checks (:func:`sb3_course.launcher.checks.check_hyperparameters`) on generated hyperparameter dicts,
  for each of our algorithms and stock DQN / A2C: accepted, or a ``ValueError`` naming a key, never another exception;
- the argument parsing of ``sb3-course train`` / ``enjoy`` / ``collect`` / ``compare`` / ``evaluate-offline`` on
  generated argument lists (the real parsers' options with generated values, plus junk tokens): ``main([...])``
  either gets past parsing and checking, where a sentinel stops it before any env is made, or exits with status 2
  and exactly one line on stderr, never a traceback.

The number of examples is the profile's (tests/conftest.py): ``HYPOTHESIS_PROFILE=fuzz`` for many.
"""

import argparse
import contextlib
import functools
import io
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
import torch as th
import yaml
from helpers.algos import ZOO_NAMES
from helpers.launcher import chdir
from hypothesis import event, given
from hypothesis import strategies as st
from stable_baselines3 import DQN

from sb3_course.launcher import main
from sb3_course.launcher.checks import check_hyperparameters, valid_keys
from sb3_course.launcher.zoo import register_with_zoo, shipped_conf_file
from sb3_course.offline import collect_dataset

# ---- (a) the hyperparameter checks -----------------------------------------------------------------------------------

ALGOS_UNDER_TEST = [*ZOO_NAMES.values(), "dqn", "a2c"]
# an env each algorithm has a shipped entry for
ENTRY_ENV = {"qlearning": "FrozenLake-v1", "sarsa": "FrozenLake-v1", "expected_sarsa": "FrozenLake-v1"}
# keys no algorithm takes, or that the launcher sets itself
JUNK_KEYS = ["gama", "learning_rat", "seed", "env", "device", "verbose", "net_arch", "nenvs", "policy_kwarg"]
# strings as a yml entry or -params may hold them: schedules, numbers YAML reads as strings, the zoo's evaluated
# strings, class names it imports; none runs anything when evaluated or imported
SOURCE_STRINGS = [
    "lin_0.001", "lin_-1", "lin_nan", "lin_", "lin_1e-3_2", "1e-4", "0.99", "auto", "MlpPolicy", "CnnPolicy",
    "TabularPolicy", "nosuchpolicy", "dict(net_arch=[64])", "dict(net_arch=[0])", "dict(net_arch=[64.5])",
    "dict(net_arch=dict(pi=[8], vf=[8]))", "dict(net_arch=dict(pi=[8], qf=[-1]))", "dict(net_arch=)", "dict(net_arc=[8])",
    "dict(activation_fn=nn.ReLU)", "dict(activation_fn=nn.ReLUs)", "dict(activation_fn='relu')", "dict(initial_q=1.0)",
    "dict(n_critics=2, net_arch=[8])", "dict(norm_obs=False, norm_reward=True)", "dict(norm_ob=False)", "ReplayBuffer",
    "3", "None", "[1, 'episode']", "normal", "ornstein-uhlenbeck", "gauss", "gymnasium.wrappers.TimeLimit",
    "gymnasium.wrappers.TimeLimi", "sb3_course.callbacks.SolvedCallback", "sb3_course.nosuch.Thing", "nosuchmodule.X",
]  # fmt: skip
# neither "." (no module to import) nor "(", "*" (nothing to call, no huge power) in the free text
SAFE_ALPHABET = "abcxyz_019-+ []{}:,'\"="
NUMBERS = st.one_of(
    st.integers(-3, 3),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 0.5, 1.0, 1.5, -0.1, 1e-4, 1e5, 2**32]),
)
SCALARS = st.one_of(
    st.none(), st.booleans(), NUMBERS, st.sampled_from(SOURCE_STRINGS), st.text(alphabet=SAFE_ALPHABET, max_size=12)
)
DICT_KEYS = st.sampled_from(["net_arch", "pi", "vf", "qf", "activation_fn", "gymnasium.wrappers.TimeLimit", "x"])
VALUES = st.recursive(
    SCALARS,
    lambda children: st.one_of(
        st.lists(children, max_size=3), st.tuples(children, children), st.dictionaries(DICT_KEYS, children, max_size=3)
    ),
    max_leaves=6,
)


@functools.cache
def _entry(algo: str) -> dict[str, Any]:
    """The algorithm's shipped entry (ours, the zoo's for DQN / A2C): generated dicts change some of its keys."""
    entries = yaml.safe_load(shipped_conf_file(algo).read_text())
    return dict(entries[ENTRY_ENV.get(algo, "CartPole-v1")])


@st.composite
def hyperparameter_dicts(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    from rl_zoo3.utils import ALGOS

    register_with_zoo()
    algo = draw(st.sampled_from(ALGOS_UNDER_TEST))
    # one key in 8 is none of the algorithm's
    valid = st.sampled_from(valid_keys(ALGOS[algo]))
    keys = st.integers(0, 7).flatmap(lambda i: st.sampled_from(JUNK_KEYS) if i == 0 else valid)
    # mostly the shipped entry with a few keys changed (the checks of each value are reached), some keys deleted
    hyperparams = dict(_entry(algo)) if draw(st.integers(0, 3)) else {}
    for key in draw(st.lists(st.sampled_from(sorted(hyperparams)), max_size=1)) if hyperparams else []:
        del hyperparams[key]
    hyperparams.update(draw(st.dictionaries(keys, VALUES, max_size=4)))
    return algo, hyperparams


@given(hyperparameter_dicts())
def test_hyperparameter_checks_accept_or_name_a_key(generated: tuple[str, dict[str, Any]]) -> None:
    from rl_zoo3.utils import ALGOS

    algo, hyperparams = generated
    try:
        check_hyperparameters(algo, ALGOS[algo], hyperparams, lambda key: "-params")
        event("accepted")
    except ValueError as error:
        message = str(error)
        event(f"refused: {message.split('=')[0].split(' (')[0][:40]}")
        # the key it refuses (a missing one, or noise_std missing beside noise_type)
        assert any(key in message for key in [*hyperparams, "policy", "n_timesteps", "noise_std"]), message
        assert "\n" not in message.strip(), message


# ---- (b) the launcher's argument parsing -----------------------------------------------------------------------------


class _Passed(BaseException):
    """Raised where parsing and checking are over, before any env is made (a BaseException: nothing catches it)."""


class _Captured(BaseException):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def _stop(*args: Any, **kwargs: Any) -> None:
    raise _Passed()


# the commands, with the arguments every generated list starts with: a valid command line (the folders the test's),
# which the generated options change (argparse keeps an option's last value)
COMMANDS: dict[str, list[str]] = {
    "train": ["--algo", "reinforce", "-n", "64", "-f", "runs"],
    "enjoy": ["--algo", "reinforce", "-f", "logs", "--no-render"],
    "collect": ["--env", "CartPole-v1", "--random", "--n-steps", "10", "--dataset-id", "test/new-v0"],
    "compare": ["--algos", "reinforce", "--envs", "CartPole-v1", "--seeds", "1", "-n", "64", "--out", "compare"],
    "evaluate-offline": ["--algo", "dqn", "--model", "dqn.zip", "--dataset", "test/x-v0", "--n-iterations", "1"],
}
# options never generated: folders and files written (the test's own above), --help
SKIPPED = {"help", "log_folder", "tensorboard_log", "optimization_log_path", "folder", "out", "output_folder", "reward_log"}
# values for options whose text names something: files, modules, envs
NAMED: dict[str, list[str]] = {
    "env": ["CartPole-v1", "Pendulum-v1", "FrozenLake-v1", "CartPoel-v1", "", "nosuch/Env-v0"],
    "envs": ["CartPole-v1", "Pendulum-v1", "CartPoel-v1"],
    "algo": ["reinforce", "fqi", "qlearning", "dqn", "a2c", "ppo", "sac", "nosuchalgo"],
    "algos": ["reinforce", "dqn", "nosuchalgo"],
    "conf_file": ["tiny.yml", "empty.yml", "nope.yml", "not_yaml.yml", "x.py", "nosuch_module", "sb3_course.nope", ""],
    "trained_agent": ["", "nope.zip", "model.txt", "dqn.zip"],
    "model": ["dqn.zip", "nope.zip", "model.txt"],
    "storage": ["study.log", "sqlite:///study.db", "postgresql+pg8000://u@127.0.0.1/db", "postgress://u@h/db", "", "s.db"],
    "study_name": ["shared", "nope"],
    "gym_packages": ["nosuch_package", "gymnasium", "os.nosuch"],
    "dataset_id": ["test/x-v0", "test/x", "x"],
    "dataset": ["test/x-v0", "nope", "buffer.pkl"],
    "from_logs": ["logs", "nope"],
    "check": ["nope.json", "tiny.yml"],
    "device": ["auto", "cpu", "cuda", "cuda:1", "gpu0", ""],
    "threshold": ["100", "CartPole-v1=100", "x", "=1"],
    "ray_address": ["auto"],
    "executor": ["local", "ray", "nope"],
    "load_checkpoint": ["5", "x"],
}
# key:value tokens of -params, --env-kwargs
PARAM_KEYS = ["gamma", "n_envs", "n_timesteps", "policy_kwargs", "learning_rate", "batch_size", "train_freq",
              "normalize", "n_episodes", "gama", "seed", "max_episode_steps", "render_mode", "foo", "frame_stack",
              "noise_type"]  # fmt: skip
PARAM_VALUES = ["0", "-1", "1", "2.5", "1e5", "'two'", "None", "True", "float('nan')", "dict(net_arch=[0])",
                "dict(net_arch=[8])", "'dict(net_arch=)'", "[1, 'episode']", "(0, 'step')", "abc", "", "'lin_0.01'",
                "'normal'", "'human'"]  # fmt: skip
# our options (popped before the zoo parses), other tokens
JUNK = ["--nope", "-x", "junk", "--", "-", "=", "--resume", "--allow-pickle", "--trust-pickle", "--seeds-per-trial",
        "--eval-max-episode-steps", "-params", "--n-eval-envs=0", "-n=-1", "0", "-1"]  # fmt: skip
INTEGERS = st.one_of(st.integers(-3, 3), st.sampled_from([2**32, -(2**31), 10**6]), st.sampled_from(["two", "1.5", ""]))
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(["0", "-1", "x", ""]))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The files the generated arguments name: conf files, a DQN zip, a log folder with it as a REINFORCE run."""
    root = tmp_path_factory.mktemp("parsing")
    (root / "tiny.yml").write_text(yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy", "n_timesteps": 100}}))
    (root / "empty.yml").write_text("")
    (root / "not_yaml.yml").write_text("CartPole-v1:\n  policy: MlpPolicy\n   n_timesteps: 100\n")
    (root / "model.txt").write_text("not a model")
    DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8]), device="cpu").save(root / "dqn.zip")
    run = root / "logs" / "reinforce" / "CartPole-v1_1"
    run.mkdir(parents=True)
    (run / "CartPole-v1.zip").write_bytes((root / "dqn.zip").read_bytes())
    with mock.patch.dict(os.environ, {"MINARI_DATASETS_PATH": str(root / "minari")}):
        collect_dataset("CartPole-v1", "test/x-v0", 50, seed=0)
    return root


@functools.cache
def _parser(command: str) -> argparse.ArgumentParser:
    """The real parser of ``command`` (the zoo's for train / enjoy, ours for the others), as it is built."""
    parse_args, parse_known_args = argparse.ArgumentParser.parse_args, argparse.ArgumentParser.parse_known_args

    def capture(original: Any) -> Any:
        def parse(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> Any:
            if self.prog == f"sb3-course {command}":
                raise _Captured(self)
            return original(self, *args, **kwargs)

        return parse

    with (
        mock.patch.object(argparse.ArgumentParser, "parse_args", capture(parse_args)),
        mock.patch.object(argparse.ArgumentParser, "parse_known_args", capture(parse_known_args)),
        contextlib.redirect_stdout(io.StringIO()),
        pytest.raises(_Captured) as captured,
    ):
        main([command])
    return captured.value.parser


def _values(action: argparse.Action) -> st.SearchStrategy[list[str]]:
    """The value tokens of one option: from its choices, its type, or what it names, and junk."""
    from rl_zoo3.utils import StoreDict

    if action.nargs == 0:
        return st.just([])
    if isinstance(action, StoreDict):
        token = st.builds(lambda key, value: f"{key}:{value}", st.sampled_from(PARAM_KEYS), st.sampled_from(PARAM_VALUES))
    elif action.dest in NAMED:
        token = st.sampled_from(NAMED[action.dest])
    elif action.choices is not None:
        token = st.sampled_from([*map(str, action.choices), "nope"])
    elif action.type is int:
        token = INTEGERS.map(str)
    elif action.type is float:
        token = FLOATS
    else:
        token = st.sampled_from(["", "x", "0", "-1", "auto"])
    many = action.nargs in ("+", "*") or isinstance(action.nargs, int)
    return st.lists(token, min_size=0 if action.nargs == "*" else 1, max_size=3 if many else 1)


@st.composite
def command_lines(draw: st.DrawFn) -> list[str]:
    command = draw(st.sampled_from(list(COMMANDS)))
    actions = [action for action in _parser(command)._actions if action.option_strings and action.dest not in SKIPPED]
    argv = [command, *COMMANDS[command]]
    for _ in range(draw(st.integers(0, 4))):
        if draw(st.integers(0, 7)) == 0:
            argv.append(draw(st.sampled_from(JUNK)))
            continue
        action = draw(st.sampled_from(actions))
        argv += [draw(st.sampled_from(action.option_strings)), *draw(_values(action))]
    return argv


@contextlib.contextmanager
def _stopped_before_any_env(folder: Path) -> Iterator[None]:
    """Run in ``folder``; a sentinel where each command would make its first env or train; torch's threads kept."""
    import rl_zoo3.enjoy
    from rl_zoo3.exp_manager import ExperimentManager

    import sb3_course.launcher.commands.compare
    import sb3_course.offline.collect
    from sb3_course.offline.fqe import FQE

    threads = th.get_num_threads()
    try:
        with (
            chdir(folder),
            mock.patch.dict(os.environ, {"MINARI_DATASETS_PATH": str(folder / "minari")}),
            mock.patch.object(ExperimentManager, "create_envs", _stop),
            mock.patch.object(rl_zoo3.enjoy, "create_test_env", _stop),
            mock.patch.object(sb3_course.offline.collect, "collect_dataset", _stop),
            mock.patch.object(sb3_course.launcher.commands.compare, "_random_scores", _stop),
            mock.patch.object(FQE, "fit", _stop),
        ):
            yield
    finally:
        th.set_num_threads(threads)  # (the zoo sets --num-threads)


@given(command_lines())
def test_parsing_passes_or_is_one_line(folder: Path, argv: list[str]) -> None:
    stderr = io.StringIO()
    with _stopped_before_any_env(folder), contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        try:
            main(argv)
        except _Passed:
            event(f"{argv[0]}: passed")
            return
        except SystemExit as exit_info:
            code = exit_info.code
        else:
            return  # (compare --from-logs of an empty folder, say: nothing to stop)
    lines = [line for line in stderr.getvalue().splitlines() if line.strip()]
    if isinstance(code, str):  # compare's failed runs / --check: SystemExit("sb3-course compare: ..."), status 1
        assert code.startswith("sb3-course ") and "\n" not in code and not lines, (code, lines)
        return
    event(f"{argv[0]}: exit {code}")
    assert code == 2, (code, lines)
    assert len(lines) == 1 and lines[0].startswith(f"sb3-course {argv[0]}: error: "), lines
