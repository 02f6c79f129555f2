"""
The SB3 test matrix (RELIABILITY.md) for the tabular TD methods QLearning, SARSA and ExpectedSARSA: smoke and
arguments, the TD update itself, truncation vs termination, determinism, save / load, predict, spaces, callbacks,
vec envs, train / eval mode, logging, and the launcher (``sb3-course train`` / ``enjoy`` as subprocesses).
"""

import inspect
import io
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from helpers import CaptureWriter, StopAfter
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.tabular.policies import TabularPolicy
from sb3_course.tabular.td import TabularAlgorithm

ALGOS = [QLearning, SARSA, ExpectedSARSA]
ZOO_NAMES = {QLearning: "qlearning", SARSA: "sarsa", ExpectedSARSA: "expected_sarsa"}
ENV_IDS = ["FrozenLake-v1", "CliffWalking-v1", "Taxi-v4", "GridWorld-v0", "FrozenLake8x8-v1"]
REPO_ROOT = Path(__file__).resolve().parents[1]


def make_model(algo: type[TabularAlgorithm], env: Any = "FrozenLake-v1", n_envs: int = 1, **kwargs: Any) -> TabularAlgorithm:
    if isinstance(env, str):
        env = make_vec_env(env, n_envs=n_envs, seed=0)
    params: dict[str, Any] = dict(learning_rate=0.2, gamma=0.9, exploration_fraction=0.5, seed=0)
    params.update(kwargs)
    return algo("TabularPolicy", env, **params)


class ChainEnv(gym.Env):
    """
    ``s = 0, 1, 2, ...``: every step (either action) moves to ``s + 1`` with reward 1; after ``length`` steps the episode
    terminates (``terminate=True``) or is truncated by a time limit. The final observation (``length``) differs from
    the reset one (0).
    """

    def __init__(self, length: int = 3, terminate: bool = False, n_states: int | None = None):
        # n_states: observe s modulo n_states (1: a single state)
        self.n_states = length + 1 if n_states is None else n_states
        self.observation_space = spaces.Discrete(self.n_states)
        self.action_space = spaces.Discrete(2)
        self.length, self.terminate = length, terminate
        self.s = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = 0
        return self.s, {}

    def step(self, action: int):
        self.s += 1
        done = self.s == self.length
        return self.s % self.n_states, 1.0, done and self.terminate, done and not self.terminate, {}


class ShiftedSpacesEnv(gym.Env):
    """``Discrete(3, start=10)`` observations, ``Discrete(2, start=-1)`` actions; reward 1 for action -1 in state 11."""

    def __init__(self):
        self.observation_space = spaces.Discrete(3, start=10)
        self.action_space = spaces.Discrete(2, start=-1)
        self.s = 10

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, {}

    def step(self, action: int):
        assert self.action_space.contains(action), action
        reward = float(self.s == 11 and action == -1)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, reward, False, False, {}


class Recorder(BaseCallback):
    """Records locals of every step (copies)."""

    def __init__(self, *names: str):
        super().__init__()
        self.names = names
        self.records: list[dict[str, Any]] = []
        self.modes: list[bool] = []

    def _on_step(self) -> bool:
        self.records.append({name: np.array(self.locals[name], copy=True) for name in self.names})
        self.modes.append(self.model.policy.training)
        return True


# ------------------------------------------------------------------------------------------ smoke and arguments


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_run(algo, env_id):
    model = make_model(algo, env_id, n_envs=2, policy_kwargs=dict(initial_q=1.0))
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(600, log_interval=1)
    assert model.num_timesteps == 600 and model._n_updates == 300
    q = model.q_values(np.arange(model.observation_space.n))
    assert q.shape == (model.observation_space.n, model.action_space.n) and np.isfinite(q).all()
    assert np.any(q != 1.0), "nothing was learned"
    if model._episode_num > 0:
        # one dump every log_interval=1 episode
        assert len(writer.dumps) == model._episode_num
        for dump in writer.dumps:
            for key in ("train/learning_rate", "rollout/exploration_rate", "time/fps", "time/episodes", "rollout/ep_rew_mean"):
                assert key in dump and np.isfinite(dump[key]), key
        # (two episodes that end at the same step: the second dump has no new TD errors)
        td_errors = [dump["train/td_error"] for dump in writer.dumps if "train/td_error" in dump]
        assert len(td_errors) > 0 and np.all(np.isfinite(td_errors)) and max(td_errors) > 0
        assert writer.dumps[-1]["rollout/exploration_rate"] == pytest.approx(model.exploration_rate)
        assert writer.dumps[-1]["train/learning_rate"] == pytest.approx(0.2)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    ("name", "value", "accepted"),
    [
        ("gamma", 1.5, r"a float in \[0, 1\]"),
        ("exploration_fraction", -0.1, r"a float in \[0, 1\]"),
        ("exploration_initial_eps", 2.0, r"a probability in \[0, 1\]"),
        ("exploration_final_eps", -0.5, r"a probability in \[0, 1\]"),
        ("learning_rate", 0.0, "a float > 0 or a schedule"),
    ],
)
def test_invalid_arguments(algo, name, value, accepted):
    with pytest.raises(ValueError, match=rf"Invalid {name}={value!r}: expected {accepted}"):
        make_model(algo, **{name: value})


@pytest.mark.parametrize("algo", ALGOS)
def test_schedules(algo):
    # learning-rate schedule of the progress remaining, linear epsilon from 1 to 0.1 over the first half
    model = make_model(algo, n_envs=4, learning_rate=LinearSchedule(0.5, 0.1, 1.0), exploration_final_eps=0.1)
    recorder = Recorder("states")
    alphas, epsilons = [], []

    class Schedules(BaseCallback):
        def _on_step(self) -> bool:
            alphas.append(self.model._alpha)
            epsilons.append(self.model.exploration_rate)
            return True

    model.learn(4000, callback=[recorder, Schedules()])
    progress = 1.0 - np.arange(0, 4000, 4) / 4000
    np.testing.assert_allclose(alphas, 0.5 - 0.4 * (1 - progress))
    np.testing.assert_allclose(epsilons, np.where(1 - progress > 0.5, 0.1, 1.0 - 0.9 * (1 - progress) / 0.5))
    # exploration_fraction=0: epsilon is the final value from the start
    constant = make_model(algo, exploration_fraction=0.0, exploration_initial_eps=1.0, exploration_final_eps=0.1)
    constant.learn(10)
    assert constant.exploration_rate == 0.1


# ----------------------------------------------------------------------------------------------- the TD update


def test_duplicates_move_a_pair_by_the_mean_td_error():
    model = make_model(QLearning, n_envs=1, gamma=0.5)
    model.learn(0)
    model._q[:] = 0.0
    model._q[5] = [1.0, 2.0, 0.0, 0.0]
    model._alpha = 0.5
    states, actions = np.array([0, 0, 0, 1]), np.array([2, 2, 2, 3])
    rewards = np.array([1.0, 0.0, 2.0, 4.0], dtype=np.float32)
    next_states = np.array([5, 5, 5, 5])
    terminated = np.array([False, True, False, False])
    td_errors = model.train(states, actions, rewards, next_states, terminated)
    # targets r + 0.5 * max Q(5) = 2, 0 (terminated), 3 and 5
    np.testing.assert_allclose(td_errors, [2.0, 0.0, 3.0, 5.0])
    # (0, 2) moved once by alpha * mean(2, 0, 3), (1, 3) by alpha * 5
    assert model._q[0, 2] == pytest.approx(0.5 * 5 / 3)
    assert model._q[1, 3] == pytest.approx(2.5)
    assert np.count_nonzero(model._q) == 4
    # the parameter shares the memory of the numpy table
    assert model.policy.q_table[0, 2].item() == pytest.approx(0.5 * 5 / 3)


@pytest.mark.parametrize("algo", ALGOS)
def test_one_env_is_the_textbook_update(algo):
    # replay the transitions of a run through the textbook's sequential update: the same table comes out
    env = make_vec_env("FrozenLake-v1", n_envs=1, seed=3)
    model = make_model(algo, env, learning_rate=0.3, gamma=0.9, exploration_fraction=1.0)
    recorder = Recorder("states", "actions", "rewards", "next_states", "terminated")

    class Epsilon(BaseCallback):
        def _on_step(self) -> bool:
            recorder.records[-1]["epsilon"] = self.model.exploration_rate
            recorder.records[-1]["next_action"] = np.copy(getattr(self.model, "_next_actions", None))
            return True

    model.learn(3000, callback=[recorder, Epsilon()])
    q = np.zeros((16, 4))
    for record in recorder.records:
        s, a, r = int(record["states"][0]), int(record["actions"][0]), float(record["rewards"][0])
        # (terminated is None when no episode ended at this step)
        terminated = record["terminated"].item() is not None and bool(record["terminated"][0])
        s_next = int(record["next_states"][0])
        if algo is QLearning:
            bootstrap = q[s_next].max()
        elif algo is SARSA:
            bootstrap = q[s_next, int(record["next_action"][0])]
        else:
            eps = record["epsilon"]
            bootstrap = (1 - eps) * q[s_next].max() + eps * q[s_next].mean()
        target = r + (0.0 if terminated else 0.9 * bootstrap)
        q[s, a] += 0.3 * (target - q[s, a])
    np.testing.assert_allclose(model.q_values(np.arange(16)), q, atol=1e-12)


def test_sarsa_takes_the_action_of_its_target():
    model = make_model(SARSA, "FrozenLake-v1", n_envs=4, exploration_fraction=1.0)
    recorder = Recorder("actions", "dones")

    class NextActions(BaseCallback):
        def _on_step(self) -> bool:
            recorder.records[-1]["next_actions"] = np.copy(self.model._next_actions)
            return True

    model.learn(2000, callback=[recorder, NextActions()])
    checked = 0
    for before, after in zip(recorder.records[:-1], recorder.records[1:], strict=True):
        running = ~before["dones"]
        # the a' of the target is the action taken at the next step (where the episode goes on)
        np.testing.assert_array_equal(after["actions"][running], before["next_actions"][running])
        checked += running.sum()
    assert checked > 1000


@pytest.mark.parametrize("algo", ALGOS)
def test_truncation_bootstraps_the_final_state(algo):
    # the final state 3 is never acted in: Q(3, .) keeps initial_q = 10 and Q(2, .) -> 1 + gamma * 10
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(ChainEnv(3), max_episode_steps=3)] * 2)
    model = make_model(algo, env, gamma=0.5, learning_rate=0.5, policy_kwargs=dict(initial_q=10.0))
    model.learn(600)
    q = model.q_values([0, 1, 2, 3])
    np.testing.assert_allclose(q[:, 0], [3.0, 4.0, 6.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(q[:, 1], [3.0, 4.0, 6.0, 10.0], atol=1e-6)
    # (bootstrapping from the reset observation 0 instead would give Q = 2 everywhere)


@pytest.mark.parametrize("algo", ALGOS)
def test_termination_is_not_bootstrapped(algo):
    env = DummyVecEnv([lambda: ChainEnv(3, terminate=True)] * 2)
    model = make_model(algo, env, gamma=0.5, learning_rate=0.5, policy_kwargs=dict(initial_q=10.0))
    model.learn(600)
    np.testing.assert_allclose(model.q_values([0, 1, 2])[:, 0], [1.75, 1.5, 1.0], atol=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_infinite_horizon(algo):
    # one state, reward 1, never terminates, cut by a time limit of 5 steps: the value is the infinite-horizon
    # 1 / (1 - gamma) = 10 (SB3's test_infinite_horizon), not the 5-step return 4.1
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(ChainEnv(10**9, n_states=1), max_episode_steps=5)] * 4)
    model = make_model(algo, env, gamma=0.9, learning_rate=0.5)
    model.learn(4000)
    np.testing.assert_allclose(model.q_values(0), 10.0, rtol=1e-3)


# ---------------------------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("algo", ALGOS)
def test_deterministic(algo):
    tables, rollouts = [], []
    for _ in range(2):
        model = make_model(algo, "FrozenLake-v1", n_envs=4)
        recorder = Recorder("actions", "rewards")
        model.learn(2000, callback=recorder)
        tables.append(model.q_values(np.arange(16)))
        rollouts.append(recorder.records)
    np.testing.assert_array_equal(tables[0], tables[1])
    for first, second in zip(*rollouts, strict=True):
        np.testing.assert_array_equal(first["actions"], second["actions"])
        np.testing.assert_array_equal(first["rewards"], second["rewards"])
    other = make_model(algo, "FrozenLake-v1", n_envs=4, seed=1)
    other.learn(2000)
    assert not np.array_equal(other.q_values(np.arange(16)), tables[0])


# -------------------------------------------------------------------------------------------------- save / load

HYPERPARAMETERS = ["gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps", "learning_rate"]


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load(tmp_path, algo):
    model = make_model(algo, "FrozenLake-v1", n_envs=2, exploration_fraction=0.1, policy_kwargs=dict(initial_q=0.5))
    model.learn(2000)
    table = model.q_values(np.arange(16))
    actions, _ = model.predict(np.arange(16), deterministic=True)
    hyperparameters = {name: getattr(model, name) for name in HYPERPARAMETERS}
    epsilon, num_timesteps = model.exploration_rate, model.num_timesteps
    assert epsilon == pytest.approx(0.05)
    model.save(tmp_path / "model.zip")

    for device in ["cpu", "auto"]:
        loaded = algo.load(tmp_path / "model.zip", env=make_vec_env("FrozenLake-v1", n_envs=2, seed=1), device=device)
        np.testing.assert_array_equal(loaded.q_values(np.arange(16)), table)
        np.testing.assert_array_equal(loaded.predict(np.arange(16), deterministic=True)[0], actions)
        assert loaded.num_timesteps == num_timesteps
        assert {name: getattr(loaded, name) for name in HYPERPARAMETERS} == hyperparameters
        assert loaded.exploration_rate == epsilon
        assert loaded.policy.initial_q == 0.5
    # the exploration schedule goes on where it was (SB3 #1629): continue with reset_num_timesteps=False
    epsilons: list[float] = []

    class Epsilon(BaseCallback):
        def _on_step(self) -> bool:
            epsilons.append(self.model.exploration_rate)
            return True

    loaded.learn(1000, reset_num_timesteps=False, callback=Epsilon())
    assert loaded.num_timesteps == num_timesteps + 1000
    assert max(epsilons) == pytest.approx(0.05)
    assert not np.array_equal(loaded.q_values(np.arange(16)), table), "the loaded table did not learn"
    # load with another number of envs, then learn
    other = algo.load(tmp_path / "model.zip", env=make_vec_env("FrozenLake-v1", n_envs=3, seed=1))
    other.learn(300, reset_num_timesteps=False)
    assert other.num_timesteps == num_timesteps + 300
    # set_env (same number of envs, as SB3 requires)
    loaded.set_env(make_vec_env("FrozenLake-v1", n_envs=2, seed=2))
    loaded.learn(300, reset_num_timesteps=False)
    assert loaded.num_timesteps == num_timesteps + 1300


@pytest.mark.parametrize("algo", ALGOS)
def test_saved_table_loads_as_weights_only(tmp_path, algo):
    model = make_model(algo)
    model.learn(500)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        assert set(archive.namelist()) >= {"policy.pth", "data"}
        state = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    assert set(state) == {"q_table"}
    np.testing.assert_array_equal(state["q_table"].numpy(), model.q_values(np.arange(16)))
    # policy.save / TabularPolicy.load alone
    model.policy.save(str(tmp_path / "policy.pth"))
    policy = TabularPolicy.load(str(tmp_path / "policy.pth"))
    np.testing.assert_array_equal(policy.numpy_table(), model.policy.numpy_table())
    obs = np.arange(16)
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_load_then_learn_with_numpy_view(tmp_path):
    # the numpy view used by the steps is the loaded parameter's memory, not a stale copy
    model = make_model(QLearning)
    model.learn(500)
    model.save(tmp_path / "model.zip")
    loaded = QLearning.load(tmp_path / "model.zip", env=make_vec_env("FrozenLake-v1", n_envs=1, seed=0))
    loaded.learn(500, reset_num_timesteps=False)
    assert np.shares_memory(loaded._q, loaded.policy.q_table.detach().numpy())
    np.testing.assert_array_equal(loaded._q, loaded.q_values(np.arange(16)))


# ----------------------------------------------------------------------------------------------------- predict


@pytest.mark.parametrize("algo", ALGOS)
def test_predict(algo):
    model = make_model(algo)
    model.learn(1000)
    single, state = model.predict(3, deterministic=True)
    assert state is None
    assert isinstance(single, np.ndarray) and single.shape == () and model.action_space.contains(int(single))
    batch, _ = model.predict(np.arange(16), deterministic=True)
    assert batch.shape == (16,) and batch.dtype == np.int64 and all(model.action_space.contains(int(a)) for a in batch)
    np.testing.assert_array_equal(batch, model.q_values(np.arange(16)).argmax(axis=1))
    assert model.q_values(3).shape == (1, 4)
    # epsilon-greedy with deterministic=False, as SB3's DQN
    model.exploration_rate = 0.0
    np.testing.assert_array_equal(model.predict(np.arange(16))[0], batch)
    model.exploration_rate = 1.0
    np.random.seed(0)
    random_actions = model.predict(np.zeros(4000, dtype=np.int64))[0]
    assert np.bincount(random_actions, minlength=4) == pytest.approx([1000] * 4, rel=0.1)
    with pytest.raises(ValueError, match="not all in the observation space"):
        model.q_values([16])


@pytest.mark.parametrize("algo", ALGOS)
def test_shifted_discrete_spaces(algo):
    env = make_vec_env(ShiftedSpacesEnv, n_envs=2, seed=0)
    model = make_model(algo, env, learning_rate=0.5, gamma=0.0)
    model.learn(2000)
    q = model.q_values([10, 11, 12])
    # gamma = 0: Q(s, a) = E[r | s, a]; action -1 is column 0
    np.testing.assert_allclose(q[1], [1.0, 0.0], atol=1e-6)
    actions, _ = model.predict(np.array([10, 11, 12]), deterministic=True)
    assert actions[1] == -1 and all(model.action_space.contains(int(a)) for a in actions)


# ------------------------------------------------------------------------------------------------------ spaces


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    ("env_fn", "message"),
    [
        (
            lambda: gym.make("CartPole-v1"),
            r"does not support the observation space Box\(.*supported observation spaces: Discrete$",
        ),
        (lambda: gym.make("Pendulum-v1"), r"does not support the action space Box\(.*supported action spaces: Discrete$"),
        (
            lambda: gym.wrappers.TransformObservation(
                gym.make("FrozenLake-v1"), lambda s: np.array([s // 4, s % 4]), spaces.MultiDiscrete([4, 4])
            ),
            r"does not support the observation space MultiDiscrete\(\[4 4\]\).*supported observation spaces: Discrete$",
        ),
        (
            lambda: gym.wrappers.TransformObservation(
                gym.make("FrozenLake-v1"), lambda s: {"s": s}, spaces.Dict({"s": spaces.Discrete(16)})
            ),
            r"does not support the observation space Dict\(.*supported observation spaces: Discrete$",
        ),
    ],
)
def test_unsupported_spaces(algo, env_fn, message):
    with pytest.raises(ValueError, match=rf"^{algo.__name__} {message}"):
        algo("TabularPolicy", env_fn())


def test_tabular_policy_rejects_other_spaces():
    with pytest.raises(ValueError, match="TabularPolicy does not support the observation space Box"):
        TabularPolicy(spaces.Box(0, 1, (2,)), spaces.Discrete(2))


# --------------------------------------------------------------------------------------------------- callbacks


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 3])
def test_callback_stops_training_at_once(algo, n_envs):
    model = make_model(algo, "FrozenLake-v1", n_envs=n_envs)
    callback = StopAfter(37)
    model.learn(10_000, callback=callback)
    assert callback.calls_after_stop == 0
    assert model.num_timesteps == 37 * n_envs


@pytest.mark.parametrize("algo", ALGOS)
def test_standard_callbacks(tmp_path, algo):
    model = make_model(algo, "GridWorld-v0", n_envs=4, learning_rate=0.5, gamma=1.0)
    eval_env = make_vec_env("GridWorld-v0", n_envs=1, seed=5)
    # GridWorld's optimum is -2 on average: stop at -2.5 (10 greedy episodes)
    stop = StopTrainingOnRewardThreshold(reward_threshold=-2.5)
    evaluation = EvalCallback(eval_env, eval_freq=100, n_eval_episodes=10, callback_on_new_best=stop, warn=False)
    checkpoint = CheckpointCallback(save_freq=100, save_path=str(tmp_path), name_prefix="tabular")
    recorder = Recorder("dones")
    # (the recorder first: it sees the mode each step trains in, before EvalCallback's predict() of that step)
    model.learn(200_000, callback=[recorder, evaluation, checkpoint])
    assert model.num_timesteps < 200_000, "StopTrainingOnRewardThreshold did not stop training"
    assert evaluation.best_mean_reward >= -2.5
    assert len(list(tmp_path.glob("tabular_*_steps.zip"))) >= 1
    # training runs in train mode, even after EvalCallback's predict() (eval mode)
    assert all(recorder.modes)
    model.predict(np.arange(16), deterministic=True)
    assert not model.policy.training


# ---------------------------------------------------------------------------------------------------- vec envs


def test_dummy_and_subproc_vec_envs_learn_the_same_table():
    # (a SubprocVecEnv worker does not import sb3_course: the "module:EnvId" form registers GridWorld-v0 there)
    subproc = make_vec_env("sb3_course:GridWorld-v0", n_envs=3, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        for algo in ALGOS:
            tables = []
            for env in (make_vec_env("GridWorld-v0", n_envs=3, seed=0), subproc):
                # (the model seeds the envs again: the same start states in both)
                model = make_model(algo, env, gamma=1.0)
                model.learn(3000)
                tables.append(model.q_values(np.arange(16)))
            np.testing.assert_array_equal(tables[0], tables[1])
            assert np.any(tables[0] != 0)
    finally:
        subproc.close()


# ---------------------------------------------------------------------------------------------------- launcher


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sb3_course", *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=180
    )


@pytest.mark.parametrize(("algo", "env_id"), [("qlearning", "FrozenLake-v1"), ("sarsa", "GridWorld-v0")])
def test_launcher_train_and_enjoy(tmp_path, algo, env_id):
    proc = _run(
        "train", "--algo", algo, "--env", env_id, "-n", "2000", "--eval-freq", "500", "--eval-episodes", "5",
        "--seed", "0", "--num-threads", "1", "-f", "logs", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"Loading hyperparameters from: {REPO_ROOT / 'hyperparams' / f'{algo}.yml'}" in proc.stdout
    run = tmp_path / "logs" / algo / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file() and (run / "evaluations.npz").is_file()
    loaded = {"qlearning": QLearning, "sarsa": SARSA}[algo].load(run / f"{env_id}.zip")
    assert loaded.num_timesteps == 2000
    proc = _run("enjoy", "--algo", algo, "--env", env_id, "-f", "logs", "--no-render", "-n", "300", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Mean reward:" in proc.stdout


def test_hyperparameter_files():
    from sb3_course.zoo import OFF_POLICY, OUR_ALGOS, default_conf_file

    for algo, name in ZOO_NAMES.items():
        assert OUR_ALGOS[name].load_class() is algo
        # no replay buffer: enjoy must not pass buffer_size
        assert name not in OFF_POLICY
        entries = yaml.safe_load(default_conf_file(name).read_text())
        assert {"FrozenLake-v1", "CliffWalking-v1", "Taxi-v4", "GridWorld-v0", "default"} <= set(entries)
        signature = set(inspect.signature(algo.__init__).parameters)
        for env_id, entry in entries.items():
            assert entry["policy"] == "TabularPolicy", env_id
            assert set(entry) - {"n_timesteps", "n_envs", "policy"} <= signature, env_id


@pytest.mark.parametrize("algo", ALGOS)
def test_sampler_builds_models(algo):
    import optuna

    from sb3_course.zoo import convert_tabular_params, sample_tabular_params

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = study.ask()
        kwargs = sample_tabular_params(trial, 0, 1, {})
        assert kwargs == convert_tabular_params(trial.params)
        model = algo("TabularPolicy", "FrozenLake-v1", **kwargs)
        assert model.gamma == pytest.approx(trial.user_attrs["gamma"])
        assert model.policy.initial_q == kwargs["policy_kwargs"]["initial_q"]
        study.tell(trial, 0.0)
