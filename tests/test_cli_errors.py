"""
The launcher's user errors (sb3_course.cli_errors, sb3_course.cli_checks): one line ``sb3-course ...: error: ...``
on stderr and exit status 2, raised before any env is made; ``--traceback`` shows the traceback; a bug keeps it.
Through the real entry point, ``sb3_course.cli.main``, in-process (and twice as ``python -m sb3_course``).
"""

import argparse
import functools
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import ZOO_NAMES, output, run_module
from stable_baselines3 import DQN

from sb3_course.cli import main
from sb3_course.zoo import register_with_zoo, shipped_conf_file

TINY_ENTRY = {"policy": "MlpPolicy", "n_timesteps": 100}
TRAIN = ["train", "--algo", "reinforce", "--env", "CartPole-v1", "-n", "100", "--seed", "0", "-f", "runs"]
COLLECT = ["collect", "--env", "CartPole-v1", "--n-steps", "10", "--dataset-id", "test/x-v0"]
ENJOY = ["enjoy", "--algo", "reinforce", "--env", "CartPole-v1", "--exp-id", "1", "--no-render", "-n", "10"]
# the files the bad inputs name, relative to the folder they run in
CONF_FILES: dict[str, str] = {
    "empty.yml": "",
    "list.yml": "- CartPole-v1\n",
    "bad.yml": "CartPole-v1:\n  policy: MlpPolicy\n   n_timesteps: 100\n",
    "acrobot.yml": yaml.safe_dump({"Acrobot-v1": TINY_ENTRY}),
    "none.yml": "CartPole-v1:\n",
    "tiny.yml": yaml.safe_dump({"CartPole-v1": TINY_ENTRY}),
    "typo.yml": yaml.safe_dump({"CartPole-v1": {**TINY_ENTRY, "learning_rat": 0.001}}),
    "no_policy.yml": yaml.safe_dump({"CartPole-v1": {"n_timesteps": 100}}),
    "no_steps.yml": yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy"}}),
    "string_steps.yml": "CartPole-v1:\n  policy: MlpPolicy\n  n_timesteps: 1e5\n",  # YAML 1.1: a string
    "callback.yml": yaml.safe_dump(
        {"CartPole-v1": {**TINY_ENTRY, "callback": [{"sb3_course.callbacks.SolvedCallback": {"treshold": 5}}]}}
    ),
    "wrapper.yml": yaml.safe_dump({"CartPole-v1": {**TINY_ENTRY, "env_wrapper": "gymnasium.wrappers.TimeLimi"}}),
    "kwargs.yml": yaml.safe_dump({"CartPole-v1": {**TINY_ENTRY, "policy_kwargs": "dict(net_arch=[16"}}),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the conf files above, a DQN zip ``dqn.zip`` and the same zip as a REINFORCE run in ``logs/``."""
    root = tmp_path_factory.mktemp("bad_inputs")
    for name, text in CONF_FILES.items():
        (root / name).write_text(text)
    DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8]), device="cpu").save(root / "dqn.zip")
    run = root / "logs" / "reinforce" / "CartPole-v1_1"
    run.mkdir(parents=True)
    (run / "CartPole-v1.zip").write_bytes((root / "dqn.zip").read_bytes())
    return root


@pytest.fixture
def in_files(files: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(files)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return files


def _error_line(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    """:return: the one line ``main(argv)`` printed on stderr as it exited with status 2"""
    with pytest.raises(SystemExit) as excinfo:
        main(argv)
    err = capsys.readouterr().err
    assert excinfo.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("sb3-course"), err
    return lines[0]


# (arguments, what the one line must say: the bad value, and what is accepted or the algorithms involved)
BAD_INPUTS: dict[str, tuple[list[str], list[str]]] = {
    "unknown_key_ours": ([*TRAIN, "-params", "gama:0.9"], ["'gama'", "did you mean 'gamma'?", "n_episodes", "n_envs"]),
    "unknown_key_stock": ([*TRAIN[:2], "ppo", *TRAIN[3:], "-params", "n_step:8"], ["'n_step'", "n_steps", "n_epochs"]),
    "unknown_key_yml": ([*TRAIN, "-conf", "typo.yml"], ["'learning_rat'", "'typo.yml' entry 'CartPole-v1'"]),
    "launcher_key": ([*TRAIN, "-params", "seed:3"], ["'seed'", "--seed"]),
    "not_python": ([*TRAIN, "-params", "gamma:abc"], ["'gamma:abc'", "NameError", "Python value"]),
    "string_number": ([*TRAIN, "-params", "gamma:'abc'"], ["gamma='abc'", "expected a number"]),
    "string_schedule": ([*TRAIN, "-params", "learning_rate:'fast'"], ["learning_rate='fast'", "lin_"]),
    "yml_string_number": ([*TRAIN, "-conf", "string_steps.yml"], ["n_timesteps='1e5'", "1.0e-4"]),
    "out_of_range": ([*TRAIN, "-params", "gamma:1.5"], ["1.5"]),
    "bad_env": ([*TRAIN[:3], "--env", "CartPoel-v1", *TRAIN[5:]], ["CartPoel-v1", "CartPole-v1"]),
    "missing_trained_agent": ([*TRAIN, "-i", "nope.zip"], ["'nope.zip'", "no such file"]),
    "other_algos_trained_agent": ([*TRAIN, "-i", "dqn.zip"], ["'dqn.zip'", "DQN (--algo dqn)", "REINFORCE"]),
    "empty_yml": ([*TRAIN, "-conf", "empty.yml"], ["'empty.yml'", "empty"]),
    "missing_yml": ([*TRAIN, "-conf", "nope.yml"], ["'nope.yml'", "no such file"]),
    "not_yaml": ([*TRAIN, "-conf", "bad.yml"], ["'bad.yml'", "line 3"]),
    "yml_list": ([*TRAIN, "-conf", "list.yml"], ["'list.yml'", "holds a list"]),
    "yml_no_entry": ([*TRAIN, "-conf", "acrobot.yml"], ["'CartPole-v1'", "'Acrobot-v1'"]),
    "yml_empty_entry": ([*TRAIN, "-conf", "none.yml"], ["'CartPole-v1' is None"]),
    "yml_no_policy": ([*TRAIN, "-conf", "no_policy.yml"], ["'policy'", "'MlpPolicy'"]),
    "yml_no_n_timesteps": ([*TRAIN[:5], "-conf", "no_steps.yml"], ["'n_timesteps'", "-n"]),
    "yml_callback_argument": ([*TRAIN, "-conf", "callback.yml"], ["'treshold'", "threshold"]),
    "yml_wrapper_name": ([*TRAIN, "-conf", "wrapper.yml"], ["'gymnasium.wrappers.TimeLimi'"]),
    "yml_policy_kwargs": ([*TRAIN, "-conf", "kwargs.yml"], ["policy_kwargs='dict(net_arch=[16'", "SyntaxError"]),
    "dataset_without_version_fqi": ([*TRAIN[:2], "fqi", *TRAIN[3:], "-params", "dataset:'cart/pole'"], ["'cart/pole'"]),
    "unknown_algo": ([*TRAIN[:2], "nosuchalgo"], ["'nosuchalgo'", "'reinforce'", "'dqn'"]),
    "unknown_command": (["trian"], ["'trian'", "train, enjoy"]),
    "collect_missing_model": ([*COLLECT, "--model", "nope.zip", "--algo", "dqn"], ["'nope.zip'", "no such file"]),
    "collect_other_algos_model": ([*COLLECT, "--model", "dqn.zip", "--algo", "reinforce"], ["DQN", "REINFORCE"]),
    "collect_dataset_without_version": ([*COLLECT[:-1], "test/x", "--random"], ["'test/x'", "-vN is missing"]),
    "collect_bad_env": ([*COLLECT, "--random", "--env", "CartPoel-v1"], ["CartPoel"]),
    "enjoy_other_algos_zip": ([*ENJOY, "-f", "logs"], ["was saved by DQN (--algo dqn), not by REINFORCE (--algo reinforce)"]),
    "enjoy_other_algos_zip_trusted": ([*ENJOY, "-f", "logs", "--trust-pickle"], ["DQN (--algo dqn)", "REINFORCE"]),
    "enjoy_missing_folder": ([*ENJOY, "-f", "nologs"], ["nologs/reinforce", "assertion in"]),
}  # fmt: skip


# the algorithms' own checks: in their constructors, after the zoo made the run folder and the env (before any step)
IN_CONSTRUCTOR = ("out_of_range", "dataset_without_version_fqi")


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_is_one_line(case: str, in_files: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv, expected = BAD_INPUTS[case]
    runs = tmp_path / "runs"
    line = _error_line([*argv, "-f", str(runs)] if argv[0] == "train" else argv, capsys)
    prog = "sb3-course" if case == "unknown_command" else f"sb3-course {argv[0]}"
    assert line.startswith(f"{prog}: error: "), line
    for text in expected:
        assert text in line, line
    assert case in IN_CONSTRUCTOR or not runs.exists()  # reported before the zoo made a run folder


@pytest.mark.parametrize("algo", [*ZOO_NAMES.values(), "ppo", "dqn", "sac", "qrdqn"])
def test_unknown_key_lists_the_valid_ones(algo: str, in_files: Path, capsys: pytest.CaptureFixture) -> None:
    from rl_zoo3.utils import ALGOS

    from sb3_course.cli_checks import valid_keys

    register_with_zoo()
    line = _error_line(["train", "--algo", algo, "--env", "CartPole-v1", "-conf", "tiny.yml", "-params", "gama:0.9"], capsys)
    keys = valid_keys(ALGOS[algo])
    assert f"'gama' for --algo {algo}" in line and line.endswith(f"Valid keys: {', '.join(keys)}"), line
    # the constructor's parameters and the zoo's own keys, less what the launcher sets itself
    assert {"gamma", "learning_rate", "policy_kwargs", "n_timesteps", "n_envs", "normalize", "callback"} <= set(keys)
    assert not {"env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model", "normalize_kwargs"} & set(keys)


@pytest.mark.parametrize("algo", [*ZOO_NAMES.values(), "ppo", "a2c", "dqn", "sac", "td3", "qrdqn", "tqc", "trpo"])
def test_shipped_conf_files_pass_the_checks(algo: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from rl_zoo3.utils import ALGOS

    from sb3_course import cli_checks

    register_with_zoo()
    monkeypatch.setattr(cli_checks, "IMPORTED_KEYS", ())  # (some wrappers are of env packages not installed here)
    entries = yaml.safe_load(shipped_conf_file(algo).read_text())
    for env_id, entry in entries.items():
        cli_checks.check_hyperparameters(
            algo, ALGOS[algo], dict(entry), functools.partial(str.format, env_id)
        )  # origin: the env id


def test_checks_come_before_any_env(in_files: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    from rl_zoo3.exp_manager import ExperimentManager

    def no_env(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("an env was made")

    monkeypatch.setattr(ExperimentManager, "create_envs", no_env)
    assert "'gama'" in _error_line([*TRAIN, "-params", "gama:0.9"], capsys)
    assert "'1e5'" in _error_line([*TRAIN, "-conf", "string_steps.yml"], capsys)


def test_traceback_option_and_bugs(in_files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rl_zoo3.utils import StoreDict

    from sb3_course import cli_checks

    store_dict, error = StoreDict.__call__, argparse.ArgumentParser.error
    # --traceback, anywhere: the exception itself
    with pytest.raises(ValueError, match="Unknown hyperparameter 'gama'"):
        main([TRAIN[0], "--traceback", *TRAIN[1:], "-params", "gama:0.9"])

    # a bug (here a KeyError inside the checks) is no user error: its traceback, even without --traceback
    def buggy(algo_class: type) -> list[str]:
        raise KeyError("bug")

    monkeypatch.setattr(cli_checks, "valid_keys", buggy)
    with pytest.raises(KeyError, match="bug"):
        main([*TRAIN, "-params", "gama:0.9"])
    # the zoo's and argparse's classes are restored
    assert StoreDict.__call__ is store_dict and argparse.ArgumentParser.error is error


def test_n_timesteps_from_the_command_line(in_files: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # an entry without n_timesteps trains with -n (the zoo alone fails on a KeyError there)
    main([*TRAIN[:5], "-conf", "no_steps.yml", "-n", "32", "--eval-freq", "-1", "-f", str(tmp_path / "runs")])
    assert (tmp_path / "runs" / "reinforce" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()
    capsys.readouterr()


def test_real_entry_point(files: Path) -> None:
    proc = run_module(*TRAIN, "-params", "gama:0.9", cwd=files)
    assert not (files / "runs").exists()
    assert proc.returncode == 2, output(proc)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sb3-course train: error: Unknown hyperparameter 'gama'"), output(proc)
    proc = run_module(*TRAIN, "-params", "gama:0.9", "--traceback", cwd=files)
    assert proc.returncode == 1, output(proc)
    assert proc.stderr.startswith("Traceback (most recent call last):"), output(proc)
    assert proc.stderr.strip().splitlines()[-1].startswith("ValueError: Unknown hyperparameter 'gama'"), output(proc)
