"""
The launcher's user errors (sb3_course.launcher.errors, sb3_course.launcher.checks): one line ``sb3-course ...: error: ...``
on stderr and exit status 2, raised before any env is made; ``--traceback`` shows the traceback; a bug keeps it.
Through the real entry point, ``sb3_course.launcher.main``, in-process (and twice as ``python -m sb3_course``).
"""

import argparse
import functools
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers.algos import ZOO_NAMES
from helpers.launcher import output, run_module
from stable_baselines3 import DQN

from sb3_course.launcher import main
from sb3_course.launcher.zoo import register_with_zoo, shipped_conf_file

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
IN_CONSTRUCTOR = ("dataset_without_version_fqi",)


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

    from sb3_course.launcher.checks import valid_keys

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

    from sb3_course.launcher import checks as cli_checks

    register_with_zoo()
    monkeypatch.setattr(cli_checks, "IMPORTED_KEYS", ())  # (some wrappers are of env packages not installed here)
    entries = yaml.safe_load(shipped_conf_file(algo).read_text())
    for env_id, entry in entries.items():
        cli_checks.check_hyperparameters(
            algo, ALGOS[algo], dict(entry), functools.partial(str.format, env_id)
        )  # origin: the env id


A2C = [*TRAIN[:2], "a2c", *TRAIN[3:]]
DQN_ = [*TRAIN[:2], "dqn", *TRAIN[3:]]
TD3 = [*TRAIN[:2], "td3", "--env", "Pendulum-v1", *TRAIN[5:]]
OPTIMIZE = [*TRAIN, "-optimize", "--n-trials", "1", "--n-evaluations", "1", "--no-optim-plots"]
RECORD = ["record-video", *ENJOY[1:-3], "-n", "10", "-o", "video"]
LAYERS = "a list of layer sizes, integers >= 1"
# The zoo-level arguments and keys the checks once let through (a traceback, or training on nonsense): the one line
# names the value and what is accepted, before any env is made.
ODD_INPUTS: dict[str, tuple[list[str], list[str]]] = {
    "n_envs_0": ([*TRAIN, "-params", "n_envs:0"], ["n_envs=0", "an integer >= 1"]),
    "n_envs_negative": ([*TRAIN, "-params", "n_envs:-1"], ["n_envs=-1", "an integer >= 1"]),
    "n_envs_float": ([*TRAIN, "-params", "n_envs:2.5"], ["n_envs=2.5", "an integer >= 1"]),
    "n_envs_bool": ([*TRAIN, "-params", "n_envs:True"], ["n_envs=True", "an integer >= 1"]),
    "n_timesteps_key_0": ([*TRAIN[:5], *TRAIN[7:], "-params", "n_timesteps:0"], ["n_timesteps=0", "a number >= 1"]),
    "frame_stack_0": ([*TRAIN, "-params", "frame_stack:0"], ["frame_stack=0", "an integer >= 1"]),
    "net_arch_0": ([*TRAIN, "-params", "policy_kwargs:dict(net_arch=[0])"], ["net_arch=[0]", LAYERS]),
    "net_arch_negative": ([*TRAIN, "-params", "policy_kwargs:dict(net_arch=[-4])"], ["net_arch=[-4]", LAYERS]),
    "net_arch_float": ([*TRAIN, "-params", "policy_kwargs:dict(net_arch=[64.5])"], ["net_arch=[64.5]", LAYERS]),
    "net_arch_dqn": ([*DQN_, "-params", "policy_kwargs:dict(net_arch=[0])"], ["net_arch=[0]", LAYERS]),
    "net_arch_dict": ([*A2C, "-params", "policy_kwargs:dict(net_arch=dict(pi=[0], vf=[8]))"], ["its pi=[0]", LAYERS]),
    "net_arch_dict_key": ([*A2C, "-params", "policy_kwargs:dict(net_arch=dict(p=[8]))"], ["key 'p'", "'pi', 'vf', 'qf'"]),
    "policy_kwargs_typo": ([*TRAIN, "-params", "policy_kwargs:dict(net_arc=[8])"], ["'net_arc'", "did you mean 'net_arch'?"]),
    "policy_kwargs_tabular": ([*TRAIN[:2], "qlearning", "--env", "FrozenLake-v1", *TRAIN[5:], "-params",
                               "policy_kwargs:dict(net_arch=[8])"], ["'net_arch' for TabularPolicy", "initial_q"]),
    "policy_kwargs_not_dict": ([*TRAIN, "-params", "policy_kwargs:3"], ["policy_kwargs=3", "expected a dict"]),
    "activation_fn": ([*TRAIN, "-params", "policy_kwargs:dict(activation_fn='relu')"], ["'relu'", "nn.ReLU"]),
    "a2c_gamma_nan": ([*A2C, "-params", "gamma:float('nan')"], ["gamma=nan", "a number in [0, 1]"]),
    "a2c_n_steps_0": ([*A2C, "-params", "n_steps:0"], ["n_steps=0", "an integer >= 1"]),
    "dqn_learning_rate": ([*DQN_, "-params", "learning_rate:-1"], ["learning_rate=-1", "a finite number > 0"]),
    "dqn_schedule": ([*DQN_, "-params", "learning_rate:'lin_-0.1'"], ["learning_rate='lin_-0.1'", "initial value > 0"]),
    "dqn_batch_size_0": ([*DQN_, "-params", "batch_size:0"], ["batch_size=0", "an integer >= 1"]),
    "dqn_train_freq_0": ([*DQN_, "-params", "train_freq:0"], ["train_freq=0", "'step' or 'episode'"]),
    "dqn_train_freq_unit": ([*DQN_, "-params", "train_freq:(4,'steps')"], ["train_freq=(4, 'steps')"]),
    "dqn_gradient_steps_0": ([*DQN_, "-params", "gradient_steps:0"], ["gradient_steps=0", "or -1"]),
    "dqn_exploration": ([*DQN_, "-params", "exploration_final_eps:2"], ["exploration_final_eps=2", "[0, 1]"]),
    "dqn_target_update_0": ([*DQN_, "-params", "target_update_interval:0"], ["target_update_interval=0"]),
    "td3_noise_type": ([*TD3, "-params", "noise_type:'gauss'"], ["noise_type='gauss'", "'normal' or 'ornstein-uhlenbeck'"]),
    "n_timesteps_0": ([*TRAIN[:5], "-n", "0", *TRAIN[7:]], ["-n/--n-timesteps: invalid value 0", "an integer >= 1"]),
    "n_timesteps_negative": ([*TRAIN[:5], "-n", "-7", *TRAIN[7:]], ["invalid value -7", "-1, the default"]),
    "eval_episodes_0": ([*TRAIN, "--eval-episodes", "0"], ["--eval-episodes: invalid value 0", "an integer >= 1"]),
    "eval_episodes_negative": ([*TRAIN, "--eval-episodes", "-1"], ["--eval-episodes: invalid value -1"]),
    "n_eval_envs_0": ([*TRAIN, "--n-eval-envs", "0"], ["--n-eval-envs: invalid value 0", "an integer >= 1"]),
    "num_threads_0": ([*TRAIN, "--num-threads", "0"], ["--num-threads: invalid value 0", "-1 for PyTorch's default"]),
    "num_threads_negative": ([*TRAIN, "--num-threads", "-3"], ["--num-threads: invalid value -3"]),
    "log_interval_0": ([*TRAIN, "--log-interval", "0"], ["--log-interval: invalid value 0", "-2 (no logging)"]),
    "seed_too_large": ([*TRAIN[:7], "--seed", str(2**32), *TRAIN[9:]], ["--seed: invalid value 4294967296", "2**32 - 1"]),
    "device": ([*TRAIN, "--device", "gpu0"], ["--device: invalid value 'gpu0'", "cuda:N"]),
    "env_kwargs": ([*TRAIN, "--env-kwargs", "foo:1"], ["--env-kwargs 'foo' for CartPole-v1", "sutton_barto_reward"]),
    "eval_env_kwargs": ([*TRAIN, "--eval-env-kwargs", "max_episode_step:9"], ["did you mean 'max_episode_steps'?"]),
    "gym_packages": ([*TRAIN, "--gym-packages", "nosuch_package"], ["--gym-packages: no module 'nosuch_package'"]),
    "conf_module": ([*TRAIN, "--conf-file", "nosuch_module"], ["--conf-file 'nosuch_module'", "e.g. my_package"]),
    "trial_id_alone": ([*TRAIN, "--trial-id", "0"], ["--trial-id needs --storage and --study-name"]),
    "n_trials_0": ([*OPTIMIZE, "--n-trials", "0"], ["--n-trials: invalid value 0", "an integer >= 1"]),
    "n_trials_negative": ([*OPTIMIZE, "--n-trials", "-1"], ["--n-trials: invalid value -1"]),
    "n_evaluations_0": ([*OPTIMIZE, "--n-evaluations", "0"], ["--n-evaluations: invalid value 0"]),
    "n_jobs_0": ([*OPTIMIZE, "--n-jobs", "0"], ["--n-jobs: invalid value 0", "-1 for one per CPU"]),
    "max_total_trials_0": ([*OPTIMIZE, "--max-total-trials", "0"], ["--max-total-trials: invalid value 0"]),
    "n_startup_trials_negative": ([*OPTIMIZE, "--n-startup-trials", "-1"], ["--n-startup-trials: invalid value -1"]),
    "sampler": ([*OPTIMIZE, "--sampler", "grid"], ["--sampler: invalid choice: 'grid'", "'tpe'"]),
    "pruner": ([*OPTIMIZE, "--pruner", "nope"], ["--pruner: invalid choice: 'nope'", "'median'"]),
    "enjoy_n_0": ([*ENJOY[:-1], "0"], ["-n/--n-timesteps: invalid value 0", "an integer >= 1"]),
    "enjoy_n_negative": ([*ENJOY[:-1], "-1"], ["-n/--n-timesteps: invalid value -1"]),
    "enjoy_n_envs_0": ([*ENJOY, "--n-envs", "0"], ["--n-envs: invalid value 0", "an integer >= 1"]),
    "enjoy_n_envs_text": ([*ENJOY, "--n-envs", "two"], ["--n-envs: invalid int value: 'two'"]),
    "enjoy_exp_id": ([*ENJOY, "--exp-id", "-5"], ["--exp-id: invalid value -5", "-1: the folder itself"]),
    "enjoy_seed": ([*ENJOY, "--seed", "-1"], ["--seed: invalid value -1", "[0, 2**32 - 1]"]),
    "enjoy_env_kwargs": ([*ENJOY, "--env-kwargs", "foo:1"], ["--env-kwargs 'foo' for CartPole-v1"]),
    "record_video_n_0": ([*RECORD[:-3], "0", *RECORD[-2:]], ["-n/--n-timesteps: invalid value 0"]),
    # found by tests/test_cli_properties.py: a traceback from torch
    "evaluate_offline_device": (["evaluate-offline", "--algo", "dqn", "--model", "dqn.zip", "--dataset", "test/x-v0",
                                 "--device", "gpu0"], ["--device: invalid value 'gpu0'"]),
    "collect_device": ([*COLLECT, "--random", "--device", "gpu0"], ["--device: invalid value 'gpu0'"]),
}  # fmt: skip
SAMPLER_AUTO = ([*OPTIMIZE, "--sampler", "auto"], ["--sampler: 'auto' needs optunahub", "pip install optunahub"])
TRACK = ([*TRAIN, "--track"], ["--track: needs Weights & Biases", "pip install wandb"])


def _no_env(*args: Any, **kwargs: Any) -> None:
    raise RuntimeError("an env was made")


@pytest.mark.parametrize(
    "case",
    [
        *ODD_INPUTS,
        pytest.param("sampler_auto", marks=pytest.mark.skipif(find_spec("optunahub") is not None, reason="optunahub here")),
        pytest.param("track", marks=pytest.mark.skipif(find_spec("wandb") is not None, reason="wandb installed")),
    ],
)
def test_odd_launcher_input_is_one_line(
    case: str, in_files: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import rl_zoo3.enjoy
    from rl_zoo3.exp_manager import ExperimentManager

    monkeypatch.setattr(ExperimentManager, "create_envs", _no_env)
    monkeypatch.setattr(rl_zoo3.enjoy, "create_test_env", _no_env)
    argv, expected = {**ODD_INPUTS, "sampler_auto": SAMPLER_AUTO, "track": TRACK}[case]
    runs = tmp_path / "runs"
    line = _error_line([*argv, "-f", str(runs)] if argv[0] == "train" else argv, capsys)
    assert line.startswith(f"sb3-course {argv[0]}: error: "), line
    for text in expected:
        assert text in line, line
    assert not runs.exists()


@pytest.mark.parametrize(
    "arguments",
    [
        pytest.param(["--eval-freq", "0"], id="eval_freq_0"),  # as the zoo's negative: no evaluation
        pytest.param(["--eval-freq", "-5"], id="eval_freq_negative"),
        pytest.param(["--seed", "-1"], id="seed_random"),  # the zoo draws a seed
        pytest.param(["--save-freq", "0"], id="save_freq_0"),  # no checkpoints
        pytest.param(["-params", "n_envs:1", "policy_kwargs:dict(net_arch=[])"], id="net_arch_empty"),  # a linear policy
        pytest.param(["-n", "-1", "-params", "n_envs:1", "n_timesteps:64.0"], id="n_timesteps_float"),  # the zoo's int()
    ],
)
def test_odd_but_valid_inputs_train(arguments: list[str], in_files: Path, tmp_path: Path, capsys) -> None:
    runs = tmp_path / "runs"
    main([*TRAIN[:7], *TRAIN[9:], "--eval-freq", "-1", *arguments, "-f", str(runs)])
    capsys.readouterr()
    assert (runs / "reinforce" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


def test_checks_come_before_any_env(in_files: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    from rl_zoo3.exp_manager import ExperimentManager

    def no_env(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("an env was made")

    monkeypatch.setattr(ExperimentManager, "create_envs", no_env)
    assert "'gama'" in _error_line([*TRAIN, "-params", "gama:0.9"], capsys)
    assert "'1e5'" in _error_line([*TRAIN, "-conf", "string_steps.yml"], capsys)


def test_traceback_option_and_bugs(in_files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rl_zoo3.utils import StoreDict

    from sb3_course.launcher import checks as cli_checks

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
