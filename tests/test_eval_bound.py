"""
The bound on an evaluation episode (sb3_course.common.eval_bound, the launcher's ``--eval-max-episode-steps``): every
command and callback that evaluates ends an episode of an env without a time limit after N steps, as truncated, with a
warning naming the env and N; an env with a limit of its own keeps it; training envs are not bounded.

The env's episodes never end and raise past ``GUARD_STEPS`` (tests/eval_bound_envs.py): without the bound each of
these tests fails there instead of running forever. The launcher runs in-process (``sb3_course.launcher.main``); compare
trains in a subprocess, which imports the env with ``--gym-packages``.
"""

import os
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from eval_bound_envs import ENDLESS, ENDLESS_BOX, GUARD_STEPS, EndlessEnv
from hypothesis import given
from hypothesis import strategies as st
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_course.callbacks import QValueBiasCallback, SolvedCallback
from sb3_course.common.eval_bound import (
    DEFAULT_EVAL_MAX_EPISODE_STEPS,
    EvalEpisodeCutWarning,
    EvalTimeLimit,
    bound_eval_env,
    check_eval_max_episode_steps,
)
from sb3_course.launcher import main
from sb3_course.tabular import QLearning

BOUND = 50
OPTION = ["--eval-max-episode-steps", str(BOUND)]
CUT = rf"{ENDLESS}\S* was cut after {BOUND} steps"


def _train(folder: Path, *args: str) -> Path:
    """Train QLearning (8 envs) in-process; :return: the run's folder"""
    main(["train", "--algo", "qlearning", "--env", ENDLESS, "--seed", "0", "--num-threads", "1", "-f", str(folder), *args])
    (run,) = (folder / "qlearning").glob(f"{ENDLESS}_*")
    return run


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *expected: str) -> None:
    with pytest.raises(SystemExit) as excinfo:
        main(argv)
    assert excinfo.value.code == 2
    error = capsys.readouterr().err
    assert len(error.strip().splitlines()) == 1 and all(text in error for text in expected), error


# --- the wrapper ---------------------------------------------------------------------------------------------------


def test_bound_cuts_an_episode_as_truncated_and_warns_once() -> None:
    env = bound_eval_env(gym.make(ENDLESS), BOUND)
    assert isinstance(env, EvalTimeLimit)
    with pytest.warns(EvalEpisodeCutWarning, match=CUT) as record:
        for _ in range(2):
            env.reset(seed=0)
            flags = [env.step(0)[2:4] for _ in range(BOUND)]
            assert flags[:-1] == [(False, False)] * (BOUND - 1) and flags[-1] == (False, True)
    assert len([w for w in record if issubclass(w.category, EvalEpisodeCutWarning)]) == 1


def test_an_env_with_its_own_limit_keeps_it() -> None:
    own_spec = gym.make(ENDLESS, max_episode_steps=7)
    assert bound_eval_env(own_spec, BOUND) is own_spec
    wrapped = gym.wrappers.TimeLimit(EndlessEnv(), max_episode_steps=7)
    assert bound_eval_env(wrapped, BOUND) is wrapped
    # once bounded, bounded again is the same env
    bounded = bound_eval_env(EndlessEnv(), BOUND)
    assert bound_eval_env(bounded, 3) is bounded


def test_bound_goes_beneath_the_monitor() -> None:
    env = Monitor(EndlessEnv())
    assert bound_eval_env(env, BOUND) is env and isinstance(env.env, EvalTimeLimit)
    env.reset()
    with pytest.warns(EvalEpisodeCutWarning):
        infos = [env.step(0)[4] for _ in range(BOUND)]
    # the Monitor saw the episode end: SB3's evaluate_policy counts its episodes
    assert infos[-1]["episode"]["l"] == BOUND


@given(st.one_of(st.integers(), st.floats(allow_nan=False), st.booleans(), st.text(max_size=5), st.none()))
def test_check_accepts_exactly_the_positive_integers(value: object) -> None:
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        assert check_eval_max_episode_steps(value) == value
    else:
        with pytest.raises(ValueError, match=re.escape(f"Invalid eval_max_episode_steps={value!r}: expected an integer >= 1")):
            check_eval_max_episode_steps(value)


# --- the launcher ----------------------------------------------------------------------------------------------------


def test_train_eval_callback_is_bounded_not_training(tmp_path: Path) -> None:
    """The zoo's EvalCallback: every evaluation episode 50 steps; the training envs' episodes (60 steps each) not cut."""
    with pytest.warns(EvalEpisodeCutWarning, match=CUT):
        run = _train(tmp_path, "-n", "480", "--eval-freq", "480", "--eval-episodes", "2", "--n-eval-envs", "1", *OPTION)
    evaluations = np.load(run / "evaluations.npz")
    np.testing.assert_array_equal(evaluations["ep_lengths"], [[BOUND, BOUND]])
    np.testing.assert_array_equal(evaluations["results"], [[BOUND, BOUND]])
    monitors = sorted(run.glob("*.monitor.csv"))
    assert len(monitors) == 8 and all(len(path.read_text().splitlines()) == 2 for path in monitors)  # headers only


def test_train_keeps_the_envs_own_limit(tmp_path: Path, recwarn: pytest.WarningsRecorder) -> None:
    run = _train(tmp_path, "-n", "16", "--eval-freq", "16", "--eval-episodes", "1", "--env-kwargs", "max_episode_steps:7")
    np.testing.assert_array_equal(np.load(run / "evaluations.npz")["ep_lengths"], [[7]])
    assert not [w for w in recwarn if issubclass(w.category, EvalEpisodeCutWarning)]


def test_enjoy_and_record_video_are_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _train(tmp_path, "-n", "16", "--eval-freq", "-1")
    capsys.readouterr()
    common = ["--algo", "qlearning", "--env", ENDLESS, "-f", str(tmp_path), "--exp-id", "1"]
    with pytest.warns(EvalEpisodeCutWarning, match=CUT):
        main(["enjoy", *common, "--no-render", "-n", str(2 * BOUND + 10), *OPTION])
    out = capsys.readouterr().out
    assert out.count(f"Episode Length {BOUND}\n") == 2 and "2 Episodes" in out, out
    videos = tmp_path / "videos"
    with pytest.warns(EvalEpisodeCutWarning, match=CUT):
        main(["record-video", *common, "-n", str(BOUND + 5), "-o", str(videos), *OPTION])
    assert len(list(videos.glob("*.mp4"))) == 1


def test_the_default_bound_applies_without_the_option(tmp_path: Path) -> None:
    """No option: the zoo's EvalCallback stops an episode at 10_000 steps; the test envs and our callbacks too."""
    from rl_zoo3.utils import create_test_env

    from sb3_course.launcher.eval_limit import bounded_evaluation

    assert DEFAULT_EVAL_MAX_EPISODE_STEPS == 10_000 < GUARD_STEPS
    with pytest.warns(EvalEpisodeCutWarning, match=rf"{ENDLESS}\S* was cut after 10000 steps"):
        run = _train(tmp_path, "-n", "8", "--eval-freq", "8", "--eval-episodes", "1", "--n-eval-envs", "1")
    np.testing.assert_array_equal(np.load(run / "evaluations.npz")["ep_lengths"], [[10_000]])
    with bounded_evaluation("sb3-course enjoy", ["--algo", "qlearning"]) as argv:
        assert argv == ["--algo", "qlearning"]
        venv = create_test_env(ENDLESS, should_render=False, hyperparams={})
        assert isinstance(venv, DummyVecEnv)
        assert SolvedCallback(threshold=1.0).eval_max_episode_steps == 10_000
    # beneath the Monitor
    monitor = venv.envs[0]
    assert isinstance(monitor, Monitor) and isinstance(monitor.env, EvalTimeLimit)
    assert monitor.env.get_wrapper_attr("_max_episode_steps") == 10_000
    with bounded_evaluation("sb3-course enjoy", OPTION):
        assert SolvedCallback(threshold=1.0).eval_max_episode_steps == BOUND
    assert QValueBiasCallback(eval_max_episode_steps=3).eval_max_episode_steps == 3


@pytest.mark.parametrize("value", ["0", "-3", "abc", "1.5", "1e4"])
@pytest.mark.parametrize("command", ["train", "enjoy", "record-video"])
def test_bad_option_is_one_line(command: str, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [command, "--algo", "qlearning", "--env", ENDLESS, f"--eval-max-episode-steps={value}"]
    _one_line_error(capsys, argv, "--eval-max-episode-steps", repr(value), "an integer >= 1")


def test_missing_value_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_error(capsys, ["train", "--algo", "qlearning", "--env", ENDLESS, "--eval-max-episode-steps"], "expected one")


def test_compare_passes_the_bound_to_train(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the training subprocess imports the env's module from tests/
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "compare"
    main(["compare", "--envs", ENDLESS, "--algos", "qlearning", "--seeds", "1", "-n", "16", "--eval-freq", "8",
          "--eval-episodes", "2", "--jobs", "1", "--bootstrap-reps", "10", "--out", str(out), *OPTION,
          "--gym-packages", "eval_bound_envs"])  # fmt: skip
    (evaluations,) = (out / "runs").glob("**/evaluations.npz")
    np.testing.assert_array_equal(np.load(evaluations)["ep_lengths"], [[BOUND, BOUND], [BOUND, BOUND]])
    assert "EvalEpisodeCutWarning" in next((out / "runs").glob("**/train.log")).read_text()


# --- evaluate-offline ------------------------------------------------------------------------------------------------


def test_evaluate_offline_monte_carlo_is_bounded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_course.offline.collect import collect_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    collect_dataset("CartPole-v1", "test/bound-v0", 50, seed=0)
    PPO("MlpPolicy", "CartPole-v1", seed=0, n_steps=16, batch_size=16).save(tmp_path / "ppo.zip")
    common = ["evaluate-offline", "--algo", "ppo", "--model", str(tmp_path / "ppo.zip"), "--dataset", "test/bound-v0",
              "--n-iterations", "1", "--gradient-steps", "1", "--net-arch", "8", "--gamma", "0.9", "--device", "cpu",
              "--env", ENDLESS_BOX, "--eval-episodes", "2"]  # fmt: skip
    with pytest.warns(EvalEpisodeCutWarning, match=rf"{ENDLESS_BOX}\S* was cut after {BOUND} steps"):
        main([*common, *OPTION])
    # reward 1 at each of the 50 steps: sum_t 0.9^t
    expected = (1 - 0.9**BOUND) / (1 - 0.9)
    assert f"Monte-Carlo {expected:.3f} [{expected:.3f}, {expected:.3f}] over 2 episodes" in capsys.readouterr().out
    for value in ("0", "x"):
        _one_line_error(capsys, [*common, "--eval-max-episode-steps", value], "--eval-max-episode-steps", repr(value))


# --- our callbacks ---------------------------------------------------------------------------------------------------


def _eval_envs() -> dict[str, gym.Env | VecEnv | None]:
    return {
        "built like the training env": None,
        "a gym.Env": gym.make(ENDLESS),
        "a VecEnv with a Monitor": DummyVecEnv([lambda: Monitor(gym.make(ENDLESS))]),
    }


@pytest.mark.parametrize("kind", list(_eval_envs()))
def test_callbacks_are_bounded(kind: str) -> None:
    eval_env = _eval_envs()[kind]
    solved = SolvedCallback(threshold=1e9, eval_freq=4, n_eval_episodes=2, eval_env=eval_env, eval_max_episode_steps=BOUND)
    model = QLearning("TabularPolicy", make_vec_env(ENDLESS, n_envs=1, seed=0), seed=0)
    with pytest.warns(EvalEpisodeCutWarning, match=CUT):
        model.learn(8, callback=solved)
    assert solved.last_mean_reward == BOUND
    bias = QValueBiasCallback(eval_freq=4, n_eval_episodes=2, eval_env=_eval_envs()[kind], eval_max_episode_steps=BOUND)
    with pytest.warns(EvalEpisodeCutWarning, match=CUT):
        model.learn(4, callback=bias)
    # two episodes of 50 steps, reward 1: G_0 = sum_{t < 50} gamma^t
    assert len(bias.last_returns) == 2 * BOUND
    assert bias.last_returns[0] == pytest.approx((1 - model.gamma**BOUND) / (1 - model.gamma))


@pytest.mark.parametrize("value", [0, 2.5, True, "50"])
def test_callbacks_refuse_a_bad_bound(value: object) -> None:
    for callback in (SolvedCallback, QValueBiasCallback):
        with pytest.raises(ValueError, match=re.escape(f"Invalid eval_max_episode_steps={value!r}")):
            callback(eval_max_episode_steps=value)  # type: ignore[arg-type]
