"""
Nothing lost on Ctrl-C, and ``--resume``: a ``KeyboardInterrupt`` (or any error) in the middle of ``learn()`` of our
algorithms, or a SIGINT sent to ``sb3-course train`` (ours and stock zoo algorithms), leaves every Minari dataset being
recorded complete up to the last finished step, whatever the recorder's place in the callback list, and the model
and replay buffer saved, never half-written; ``-i model.zip --resume`` continues the run in its own folder.
"""

import os
import pickle
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from helpers.algos import MODEL_LIST, TABULAR, make_model, tabular_model
from helpers.launcher import PYTHON_M, headless_env, sigint_by_default
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_course import FQI, REINFORCE, QLearning
from sb3_course.callbacks import DatasetRecorderCallback
from sb3_course.common import interrupt
from sb3_course.common.interrupt import atomic_path, close_callbacks, critical_section, defer_sigint
from sb3_course.launcher import main
from sb3_course.launcher.resume import safe_training

# the training of the launcher tests: no evaluation, one thread
QUIET = ["--eval-freq", "-1", "--num-threads", "1", "--seed", "0"]
# FQI small enough that a round is quick; -params values as the zoo reads them
FQI_PARAMS = ["train_freq:100", "n_iterations:2", "gradient_steps:5", "batch_size:32", "policy_kwargs:dict(net_arch=[16])"]


@pytest.fixture
def python_sigint() -> Any:
    """
    Python's own SIGINT handler (KeyboardInterrupt) for the test: a test run started in the background by a
    non-interactive shell (``make test &``) inherits SIGINT ignored, and then a Ctrl-C would reach nothing.
    """
    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, saved)


@pytest.fixture(autouse=True)
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


class InterruptAt(BaseCallback):
    """Raises ``error`` at its ``n_calls``-th step, as a Ctrl-C in the middle of training would."""

    def __init__(self, n_calls: int, error: type[BaseException] = KeyboardInterrupt):
        super().__init__()
        self.at, self.error = n_calls, error

    def _on_step(self) -> bool:
        if self.n_calls == self.at:
            raise self.error(f"stopped at step {self.n_calls}")
        return True


def recorded(dataset_id: str) -> list[Any]:
    """The episodes of a local dataset, each checked to end at its last step only."""
    import minari

    episodes = list(minari.load_dataset(dataset_id).iterate_episodes())
    for episode in episodes:
        ends = episode.terminations | episode.truncations
        assert ends[-1] and not ends[:-1].any()
        assert len(episode.observations) == len(episode.rewards) + 1
    return episodes


def n_steps(dataset_id: str) -> int:
    return sum(len(episode.rewards) for episode in recorded(dataset_id))


def no_temporary_file(root: Path) -> None:
    """No hidden file or folder (our temporary ones are all hidden) and no ``*.tmp`` anywhere under ``root``."""
    leftovers = [path for path in root.rglob("*") if path.name.startswith(".") or path.name.endswith(".tmp")]
    assert not leftovers, leftovers


# ---- Python learn() ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", MODEL_LIST, ids=lambda algo: algo.__name__)
def test_interrupted_learn_closes_every_recorder(algo: type[BaseAlgorithm], tmp_path: Path) -> None:
    model = tabular_model(algo, n_envs=2) if algo in TABULAR else make_model(algo)
    n_envs, stop_at = model.n_envs, 150  # in the middle of an episode and of FQI's second round
    first = DatasetRecorderCallback("test/first-v0", flush_every=40)
    # after the callback that raises: it has seen one step fewer; inside a CallbackList
    last = DatasetRecorderCallback("test/last-v0", flush_every=40)
    with pytest.raises(KeyboardInterrupt, match="stopped at step 150"):
        model.learn(10_000, callback=[first, InterruptAt(stop_at), CallbackList([last])])
    assert model.num_timesteps == stop_at * n_envs
    assert first.n_flushes >= 2  # written before the interrupt, then the rest at it
    assert n_steps("test/first-v0") == stop_at * n_envs
    assert n_steps("test/last-v0") == (stop_at - 1) * n_envs
    no_temporary_file(tmp_path)


def test_an_error_in_learn_closes_the_recorders_too() -> None:
    model = make_model(REINFORCE)
    recorder = DatasetRecorderCallback("test/error-v0")  # nothing written before the error
    with pytest.raises(RuntimeError, match="stopped at step 30"):
        model.learn(10_000, callback=[InterruptAt(30, RuntimeError), recorder])
    assert n_steps("test/error-v0") == 29
    recorder.close()  # idempotent
    assert n_steps("test/error-v0") == 29 and recorder.n_flushes == 1


class Closable(BaseCallback):
    """Counts its ``close()`` calls."""

    def __init__(self) -> None:
        super().__init__()
        self.n_closed = 0

    def _on_step(self) -> bool:
        return True

    def close(self) -> None:
        self.n_closed += 1


def test_close_callbacks_reaches_every_callback_once() -> None:
    from stable_baselines3.common.callbacks import EvalCallback, EveryNTimesteps

    first, in_event, new_best, after_eval = Closable(), Closable(), Closable(), Closable()
    evaluation = EvalCallback(gym.make("CartPole-v1"), callback_on_new_best=new_best, callback_after_eval=after_eval)
    tree = [first, CallbackList([EveryNTimesteps(10, in_event), evaluation]), first, print]  # a function: nothing
    close_callbacks(tree)
    assert [callback.n_closed for callback in (first, in_event, new_best, after_eval)] == [1, 1, 1, 1]


def test_a_failed_write_leaves_the_dataset_as_it_was(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from minari.dataset._storages.hdf5_storage import HDF5Storage

    model = make_model(QLearning, env="FrozenLake-v1")
    recorder = DatasetRecorderCallback("test/atomic-v0", flush_every=20)
    model.learn(100, callback=recorder)
    before = n_steps("test/atomic-v0")
    assert before == 100
    append = HDF5Storage.update_episodes

    def append_then_fail(self: Any, episodes: Any) -> None:
        append(self, episodes)  # written to the copy, which is never renamed in
        raise OSError("disk full")

    # the write during training fails, and so does the one of close() when learn() stops on it
    with monkeypatch.context() as patch:
        patch.setattr(HDF5Storage, "update_episodes", append_then_fail)
        with pytest.raises(OSError, match="disk full"), pytest.warns(UserWarning, match=r"close\(\) failed"):
            model.learn(1000, callback=recorder, reset_num_timesteps=False)
    assert 100 < model.num_timesteps < 1100
    assert n_steps("test/atomic-v0") == before
    no_temporary_file(tmp_path)
    recorder.close()  # what the failed writes held is kept, and written now
    assert n_steps("test/atomic-v0") == model.num_timesteps


@pytest.mark.usefixtures("python_sigint")
def test_a_sigint_in_a_critical_section_acts_at_its_end() -> None:
    saved = signal.getsignal(signal.SIGINT)
    try:
        defer_sigint()
        defer_sigint()  # idempotent: wraps the handler once
        assert interrupt.critical_section.previous_handler is signal.default_int_handler
        with pytest.raises(KeyboardInterrupt), critical_section:
            with critical_section:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)  # the handler has run by now, and deferred
            reached_the_end = True
        assert reached_the_end
        with pytest.raises(KeyboardInterrupt):  # outside a critical section: at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    finally:
        signal.signal(signal.SIGINT, saved)


def test_atomic_path_replaces_the_file_only_when_complete(tmp_path: Path) -> None:
    target = tmp_path / "model.zip"
    target.write_text("old")
    # (SB3 adds .zip to a path without a suffix)
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "model", suffix="zip") as temporary:
        temporary.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    with atomic_path(target, suffix="zip") as temporary:
        temporary.write_text("new")
        assert target.read_text() == "old"
    assert target.read_text() == "new"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["model.zip"]


def test_saves_of_the_launcher_are_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from stable_baselines3.common import base_class

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, device="cpu")
    with safe_training("sb3-course train", []):
        model.save(tmp_path / "CartPole-v1")  # as the zoo saves: no suffix
        good = (tmp_path / "CartPole-v1.zip").read_bytes()
        save_to_zip_file = base_class.save_to_zip_file

        def write_half_then_fail(save_path: Any, *args: Any, **kwargs: Any) -> None:
            save_to_zip_file(save_path, *args, **kwargs)
            Path(save_path).write_bytes(b"half a zip")
            raise KeyboardInterrupt

        monkeypatch.setattr(base_class, "save_to_zip_file", write_half_then_fail)
        with pytest.raises(KeyboardInterrupt):
            model.save(tmp_path / "CartPole-v1")
        # the replay buffer (SB3 adds .pkl) and the VecNormalize statistics go the same way
        fqi = make_model(FQI)
        fqi.save_replay_buffer(tmp_path / "replay_buffer")
        VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")])).save(str(tmp_path / "vecnormalize.pkl"))
    assert (tmp_path / "CartPole-v1.zip").read_bytes() == good
    no_temporary_file(tmp_path)
    assert PPO.load(tmp_path / "CartPole-v1.zip").num_timesteps == 0
    assert sorted(path.name for path in tmp_path.iterdir()) == ["CartPole-v1.zip", "replay_buffer.pkl", "vecnormalize.pkl"]
    VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("CartPole-v1")]))


# ---- sb3-course train, sent SIGINT ------------------------------------------------------------------------------------


def _recorders(*dataset_ids: str) -> str:
    """The ``-params callback:`` value of one recorder per id, the last one printing each write (the marker)."""
    entries = [
        {"sb3_course.callbacks.DatasetRecorderCallback": dict(dataset_id=dataset_id, flush_every=50, verbose=0)}
        for dataset_id in dataset_ids
    ]
    entries[-1]["sb3_course.callbacks.DatasetRecorderCallback"]["verbose"] = 1
    return f"callback:{entries!r}"


def _start(algo: str, root: Path, flags: list[str], params: list[str]) -> subprocess.Popen:
    """Start a long ``sb3-course train`` run with two recorders (the second one prints its writes), output piped."""
    command = [*PYTHON_M, "train", "--algo", algo, "--env", "CartPole-v1", "-n", "1000000", "-f", "logs", *QUIET,
               *flags, "-params", *params, _recorders(f"{algo}/first-v0", f"{algo}/second-v0")]  # fmt: skip
    env = headless_env(MINARI_DATASETS_PATH=str(root / "minari"), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=sigint_by_default
    )


def _wait_for_marker(proc: subprocess.Popen, marker: str, timeout: float = 240) -> str:
    """Read the process's output until a line holds ``marker`` (it has started training); the output read so far."""
    assert proc.stdout is not None
    deadline, lines = time.monotonic() + timeout, []
    for line in proc.stdout:
        lines.append(line)
        if marker in line:
            return "".join(lines)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise AssertionError(f"no {marker!r} in the output:\n{''.join(lines)}")


@pytest.mark.parametrize("algo", ["fqi", "ppo"])
def test_sigint_to_train_saves_the_model_and_every_dataset(algo: str, tmp_path: Path) -> None:
    from rl_zoo3.utils import ALGOS

    from sb3_course.launcher.zoo import register_with_zoo

    flags, params = (["--save-replay-buffer"], FQI_PARAMS) if algo == "fqi" else ([], [])
    proc = _start(algo, tmp_path, flags, params)
    head = _wait_for_marker(proc, f"to the Minari dataset '{algo}/second-v0'")
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, head + rest
    assert "Saving to" in rest, head + rest
    register_with_zoo()
    run = tmp_path / "logs" / algo / "CartPole-v1_1"
    model = ALGOS[algo].load(run / "CartPole-v1.zip", device="cpu")
    for dataset_id in (f"{algo}/first-v0", f"{algo}/second-v0"):
        # every step the model made, but the one the SIGINT may have cut between the env and the callbacks
        assert model.num_timesteps - model.n_envs <= n_steps(dataset_id) <= model.num_timesteps, head + rest
    if algo == "fqi":
        with open(run / "replay_buffer.pkl", "rb") as file:  # our own file
            buffer = pickle.load(file)
        assert model.num_timesteps - 1 <= buffer.size() <= model.num_timesteps
    no_temporary_file(tmp_path)


# ---- sb3-course train -i model.zip --resume ---------------------------------------------------------------------------
# (in this process: the launcher's main(), run as the console script runs it)


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _train(algo: str, *args: str, env: str = "CartPole-v1") -> None:
    main(["train", "--algo", algo, "--env", env, "-f", "logs", *QUIET, *args])


def test_resume_continues_fqi(in_tmp: Path, capsys: pytest.CaptureFixture) -> None:
    run = in_tmp / "logs" / "fqi" / "CartPole-v1_1"
    evaluations = ["--eval-freq", "100", "--eval-episodes", "2"]
    _train("fqi", "-n", "300", "--save-replay-buffer", "-tb", "tb", *evaluations, "-params", *FQI_PARAMS)
    first = FQI.load(run / "CartPole-v1.zip")
    assert (first.num_timesteps, first._n_iterations) == (300, 3 * 2)  # 3 rounds of K=2 iterations
    monitor_rows = len((run / "0.monitor.csv").read_text().splitlines())
    capsys.readouterr()
    _train("fqi", "-n", "200", "-i", str(run / "CartPole-v1.zip"), "--resume", "-tb", "tb", *evaluations, "-params",
           *FQI_PARAMS)  # fmt: skip
    assert f"Resuming at num_timesteps=300 for 200 more steps, in {run}" in capsys.readouterr().out
    assert sorted(path.name for path in (in_tmp / "logs" / "fqi").iterdir()) == ["CartPole-v1_1"]
    model = FQI.load(run / "CartPole-v1.zip")
    # -n is the number of additional steps; the schedules count from the first run's start
    assert (model.num_timesteps, model._total_timesteps) == (500, 500)
    assert model._n_iterations == 5 * 2
    assert model.exploration_rate == pytest.approx(model.exploration_final_eps)
    with open(run / "replay_buffer.pkl", "rb") as file:  # saved again (our own file)
        assert pickle.load(file).size() == 500
    # the monitor file appended to, its times going on
    lines = (run / "0.monitor.csv").read_text().splitlines()
    assert len(lines) > monitor_rows and sum(line.startswith("#") for line in lines) == 1
    times = [float(line.split(",")[2]) for line in lines[2:]]
    assert times == sorted(times)
    # the evaluations appended to; one tensorboard run, continued
    assert list(np.load(run / "evaluations.npz")["timesteps"]) == [100, 200, 300, 400, 500]
    assert (run / "best_model.zip").is_file()
    assert [path.name for path in (in_tmp / "tb" / "CartPole-v1").iterdir()] == ["FQI_1"]
    # nothing left to do without -n: one line, exit 2
    with pytest.raises(SystemExit) as exit_info:
        _train("fqi", "-i", str(run / "CartPole-v1.zip"), "--resume", "-params", *FQI_PARAMS)
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"sb3-course train: error: Invalid --resume of {str(run / 'CartPole-v1.zip')!r}: it has done the 500 steps it "
        "was trained for (num_timesteps=500); expected -n N to train N more"
    )


def test_resume_finishes_a_stopped_reinforce_run(in_tmp: Path) -> None:
    run = in_tmp / "logs" / "reinforce" / "CartPole-v1_1"
    params = ["n_envs:1", "n_episodes:2", "baseline:'mean'", "policy_kwargs:dict(net_arch=[16])"]
    stop = "callback:[{'stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes': {'max_episodes': 4}}]"
    # planned for 600 steps, stopped after 4 episodes (by a callback, as a Ctrl-C would)
    _train("reinforce", "-n", "600", "-params", *params, stop)
    stopped = REINFORCE.load(run / "CartPole-v1.zip")
    assert stopped.num_timesteps < 600 and stopped._total_timesteps == 600 and stopped.mean_baseline is not None
    # a baseline no CartPole return comes near: it survives only if carried on
    stopped.mean_baseline = 1e6
    stopped.save(run / "CartPole-v1.zip")
    _train("reinforce", "-i", str(run / "CartPole-v1.zip"), "--resume", "-params", *params)
    model = REINFORCE.load(run / "CartPole-v1.zip")
    # without -n: the steps the first run had left (REINFORCE collects whole episodes: a little more)
    assert model._total_timesteps == 600 and model.num_timesteps >= 600
    assert model.mean_baseline is not None and model.mean_baseline > 1e3
    assert sorted(path.name for path in run.parent.iterdir()) == ["CartPole-v1_1"]


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "Invalid --resume without -i/--trained-agent: expected -i MODEL.zip, the saved model to continue"),
        (
            ["-i", "model.zip", "-optimize"],
            "Invalid --resume with -optimize: expected one of them (a search has no run to continue)",
        ),
    ],
)
def test_resume_refuses_bad_arguments(args: list[str], message: str, in_tmp: Path, capsys: pytest.CaptureFixture) -> None:
    make_model(FQI).save(in_tmp / "model.zip")
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "fqi", "--env", "CartPole-v1", "--resume", *args])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == f"sb3-course train: error: {message}"


def test_train_help_lists_resume(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    help_text = capsys.readouterr().out
    assert "--trained-agent" in help_text and "sb3-course train also takes:\n  --resume" in help_text
    assert "--trust-pickle        with -i MODEL.zip" in help_text


def test_without_resume_i_keeps_the_zoo_meaning(in_tmp: Path) -> None:
    _train("qlearning", "-n", "200", env="FrozenLake-v1")
    first = in_tmp / "logs" / "qlearning" / "FrozenLake-v1_1" / "FrozenLake-v1.zip"
    _train("qlearning", "-n", "100", "-i", str(first), env="FrozenLake-v1")
    # a new folder, num_timesteps started again
    again = QLearning.load(in_tmp / "logs" / "qlearning" / "FrozenLake-v1_2" / "FrozenLake-v1.zip")
    assert again._total_timesteps == 100 and 100 <= again.num_timesteps < 200  # (8 envs: a multiple of 8)


class SigintAt(BaseCallback):
    """Sends this process a real SIGINT at its ``n_calls``-th step, as a Ctrl-C in the terminal would."""

    def __init__(self, n_calls: int):
        super().__init__()
        self.at = n_calls

    def _on_step(self) -> bool:
        if self.n_calls == self.at:
            os.kill(os.getpid(), signal.SIGINT)
        return True


@pytest.mark.usefixtures("python_sigint")
def test_sigint_in_a_stock_learn_closes_the_recorders() -> None:
    """A stock SB3 learn() has no finally: the SIGINT itself writes what the recorders hold before it interrupts."""
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    first, last = DatasetRecorderCallback("test/ppo-first-v0"), DatasetRecorderCallback("test/ppo-last-v0")
    with pytest.raises(KeyboardInterrupt):
        model.learn(10_000, callback=[first, SigintAt(100), last])
    assert model.num_timesteps == 100
    # the signal acts between bytecodes: right after the callback, or at the end of the next recorded step
    assert n_steps("test/ppo-first-v0") == 100
    assert n_steps("test/ppo-last-v0") in (99, 100)
    assert not critical_section.open_recorders
