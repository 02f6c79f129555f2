"""
The course's callbacks (``sb3_course.callbacks``): the Q-value bias against the returns obtained, the Minari dataset
recorder and the "solved at" timestep, from Python (hand-checked numbers) and through the real launcher
``sb3-course train`` with a yml ``callback:`` entry for stock DQN, A2C and PPO. Minari datasets live in a temporary
``MINARI_DATASETS_PATH``.
"""

import copy
import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from sb3_contrib import ARS, QRDQN, TQC
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_atari_env, make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecFrameStack,
    VecNormalize,
    VecTransposeImage,
)

from sb3_course import FQI, REINFORCE, QLearning
from sb3_course.callbacks import DatasetRecorderCallback, QValueBiasCallback, SolvedCallback, make_eval_env_like
from sb3_course.offline.datasets import load_dataset
from sb3_course.wrappers import OneHotObservation

GAMMA = 0.99
CARTPOLE_X_LIMIT, CARTPOLE_THETA_LIMIT = 2.4, 12 * 2 * np.pi / 360


@pytest.fixture(autouse=True)
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


# ---- helpers --------------------------------------------------------------------------------------------------------


class StepLog(gym.Wrapper):
    """Records every episode the env runs: the observations, the actions it received, rewards and the end flags."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        self.episodes.append(dict(observations=[obs], actions=[], rewards=[], terminated=False, truncated=False))
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        episode = self.episodes[-1]
        episode["observations"].append(obs)
        episode["actions"].append(np.array(action))
        episode["rewards"].append(reward)
        episode["terminated"], episode["truncated"] = terminated, truncated
        return obs, reward, terminated, truncated, info

    def finished(self) -> list[dict[str, Any]]:
        return [episode for episode in self.episodes if episode["terminated"] or episode["truncated"]]


class ChainEnv(gym.Env):
    """
    States 0 -> 1 -> 2 -> 3 (terminal) whatever the action; reward 1 for the second action, 0 for the first. No spec.

    :param action_start: the first action (``Discrete(2, start=action_start)``)
    """

    observation_space = spaces.Discrete(4)

    def __init__(self, action_start: int = 0):
        self.action_space = spaces.Discrete(2, start=action_start)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self.state, {}

    def step(self, action):
        self.state += 1
        return self.state, float(action == self.action_space.start + 1), self.state == 3, False, {}


class ScaleReward(gym.Wrapper):
    """A wrapper with a parameter that gymnasium cannot record (no RecordConstructorArgs)."""

    def __init__(self, env: gym.Env, scale: float):
        super().__init__(env)
        self.scale = scale

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, self.scale * reward, terminated, truncated, info


class TinyImageEnv(gym.Env):
    """8x8 RGB observations (channel-last), episodes of 5 steps."""

    observation_space = spaces.Box(0, 255, (8, 8, 3), dtype=np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros((8, 8, 3), dtype=np.uint8), {}

    def step(self, action):
        self.t += 1
        return np.full((8, 8, 3), self.t, dtype=np.uint8), 1.0, self.t == 5, False, {}


def logged_env(env_id: str = "CartPole-v1", seed: int = 0, **make_kwargs: Any) -> DummyVecEnv:
    """A one-env eval env whose episodes are recorded by a ``StepLog`` (``env.envs[0].env``)."""
    env = DummyVecEnv([lambda: Monitor(StepLog(gym.make(env_id, **make_kwargs)))])
    env.seed(seed)
    return env


def step_log(env: DummyVecEnv, index: int = 0) -> StepLog:
    layer = env.envs[index]
    while not isinstance(layer, StepLog):
        layer = layer.env  # type: ignore[attr-defined]
    return layer


def discounted_returns(rewards: list[float], gamma: float) -> list[float]:
    """``G_t`` of every step, by the textbook backward loop."""
    returns, g = [], 0.0
    for reward in reversed(rewards):
        g = reward + gamma * g
        returns.append(g)
    return returns[::-1]


def expected_bias(episodes: list[dict[str, Any]], q_of_step, gamma: float = GAMMA) -> tuple[float, float, float]:
    """Mean and std of ``Q - G`` and the mean ``Q`` over the steps of ``episodes``; ``q_of_step(obs, action)``."""
    q_values, returns = [], []
    for episode in episodes:
        q_values += [
            q_of_step(obs, action)
            for obs, action in zip(episode["observations"][: len(episode["actions"])], episode["actions"], strict=True)
        ]
        returns += discounted_returns(episode["rewards"], gamma)
    bias = np.array(q_values) - np.array(returns)
    return float(bias.mean()), float(bias.std()), float(np.mean(q_values))


def assert_bias(callback: QValueBiasCallback, expected: tuple[float, float, float], rel: float = 1e-5) -> None:
    found = (callback.last_q_bias_mean, callback.last_q_bias_std, callback.last_q_mean)
    assert found == pytest.approx(expected, rel=rel, abs=1e-5)


def set_linear(layer: th.nn.Linear, weight: Any, bias: Any) -> None:
    with th.no_grad():
        layer.weight.copy_(th.as_tensor(np.asarray(weight, dtype=np.float32).reshape(layer.weight.shape)))
        layer.bias.copy_(th.as_tensor(np.asarray(bias, dtype=np.float32).reshape(layer.bias.shape)))


def read_progress(folder: Path) -> list[dict[str, str]]:
    with open(folder / "progress.csv") as f:
        return list(csv.DictReader(f))


def dataset_episodes(dataset_id: str) -> list[Any]:
    import minari

    return list(minari.load_dataset(dataset_id).iterate_episodes())


def _canonical(observations, actions, rewards, terminated, truncated, model) -> tuple:
    obs_dtype, action_dtype = model.observation_space.dtype, model.action_space.dtype
    return (
        np.asarray(observations, dtype=obs_dtype).tobytes(),
        np.asarray(actions, dtype=action_dtype).tobytes(),
        np.asarray(rewards, dtype=np.float32).tobytes(),
        bool(terminated),
        bool(truncated),
    )


def logged_episodes(env: VecEnv) -> list[dict[str, Any]]:
    """Every episode with at least one step that the ``StepLog`` sub-envs of ``env`` ran (the base ``DummyVecEnv``)."""
    while not isinstance(env, DummyVecEnv):
        env = env.venv  # type: ignore[attr-defined]
    return [episode for i in range(env.num_envs) for episode in step_log(env, i).episodes if episode["actions"]]


def assert_recorded_exactly(dataset_id: str, env: VecEnv, model: Any) -> list[Any]:
    """The dataset holds exactly the episodes the envs ran; those still running at the end as truncated."""
    recorded = dataset_episodes(dataset_id)
    for episode in recorded:
        # only the last step can end an episode
        assert not episode.terminations[:-1].any() and not episode.truncations[:-1].any()
    found = sorted(
        _canonical(e.observations, e.actions, e.rewards, e.terminations[-1], e.truncations[-1], model) for e in recorded
    )
    expected = []
    for e in logged_episodes(env):
        running = not (e["terminated"] or e["truncated"])
        expected.append(
            _canonical(e["observations"], e["actions"], e["rewards"], e["terminated"], e["truncated"] or running, model)
        )
    assert found == sorted(expected)
    return recorded


# ---- make_eval_env_like ---------------------------------------------------------------------------------------------


def test_eval_env_from_spec_keeps_kwargs_and_writes_no_monitor_file(tmp_path: Path) -> None:
    training = make_vec_env(
        "CartPole-v1", n_envs=2, seed=0, monitor_dir=str(tmp_path), env_kwargs=dict(sutton_barto_reward=True)
    )
    training.envs[0].unwrapped.marker = "training"  # type: ignore[attr-defined]
    eval_env = make_eval_env_like(training, seed=0)
    assert isinstance(eval_env, DummyVecEnv) and eval_env.num_envs == 1
    env = eval_env.envs[0]
    # made anew from the spec: the env kwargs and the time limit, not a copy of the training env
    assert env.unwrapped._sutton_barto_reward is True  # type: ignore[attr-defined]
    assert not hasattr(env.unwrapped, "marker")
    assert env.spec is not None and env.spec.max_episode_steps == 500
    assert isinstance(env, Monitor) and env.results_writer is None
    lines = (tmp_path / "0.monitor.csv").read_text()
    eval_env.reset()
    for _ in range(30):
        eval_env.step(np.array([0]))
    assert len(env.get_episode_lengths()) >= 2
    assert (tmp_path / "0.monitor.csv").read_text() == lines


def test_eval_env_reapplies_wrappers_built_from_the_env_alone() -> None:
    training = make_vec_env("FrozenLake-v1", n_envs=1, seed=0, wrapper_class=OneHotObservation)
    training.envs[0].unwrapped.marker = "training"  # type: ignore[attr-defined]
    eval_env = make_eval_env_like(training)
    env = eval_env.envs[0]  # type: ignore[attr-defined]
    assert not hasattr(env.unwrapped, "marker")
    layer, layers = env, []
    while isinstance(layer, gym.Wrapper):
        layers.append(type(layer))
        layer = layer.env
    # in the training env's order: Monitor inside OneHotObservation
    assert layers.index(OneHotObservation) < layers.index(Monitor)
    assert eval_env.observation_space == spaces.Box(0.0, 1.0, (16,), dtype=np.float32)


def test_eval_env_copies_a_wrapper_whose_arguments_are_unknown(tmp_path: Path) -> None:
    training = make_vec_env(
        "CartPole-v1", n_envs=2, seed=0, monitor_dir=str(tmp_path), wrapper_class=ScaleReward, wrapper_kwargs=dict(scale=3.0)
    )
    training.reset()
    state = training.envs[0].unwrapped.state.copy()  # type: ignore[attr-defined]
    eval_env = make_eval_env_like(training)
    env = eval_env.envs[0]  # type: ignore[attr-defined]
    assert isinstance(env, ScaleReward) and env.scale == 3.0
    assert env.unwrapped is not training.envs[0].unwrapped
    monitor = env.env
    assert isinstance(monitor, Monitor) and monitor.results_writer is None
    assert training.envs[0].env.results_writer is not None  # type: ignore[attr-defined]
    eval_env.reset()
    _, rewards, _, _ = eval_env.step(np.array([1]))
    assert rewards[0] == 3.0
    # the training env is untouched
    np.testing.assert_array_equal(training.envs[0].unwrapped.state, state)  # type: ignore[attr-defined]
    # an env without spec (a class, not an id) is copied too
    assert isinstance(make_eval_env_like(make_vec_env(ChainEnv, n_envs=1)).envs[0].unwrapped, ChainEnv)  # type: ignore[attr-defined]


def test_eval_env_asks_for_eval_env_when_it_cannot_be_rebuilt() -> None:
    training = SubprocVecEnv([lambda: ScaleReward(Monitor(gym.make("CartPole-v1")), scale=2.0)], start_method="fork")
    try:
        with pytest.raises(ValueError, match=r"does not record its arguments.*SubprocVecEnv.*pass eval_env="):
            make_eval_env_like(training)
        model = DQN("MlpPolicy", training, learning_starts=1000, buffer_size=100, seed=0)
        with pytest.raises(ValueError, match="pass eval_env="):
            model.learn(10, callback=SolvedCallback(threshold=1.0, eval_freq=5))
    finally:
        training.close()


def test_eval_env_mirrors_vec_normalize_and_frame_stack() -> None:
    training = VecFrameStack(
        VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0), norm_reward=True, clip_obs=5.0, gamma=0.9), n_stack=3
    )
    training.reset()
    for _ in range(20):
        training.step(np.array([0, 1]))
    normalize = training.venv
    assert isinstance(normalize, VecNormalize)
    eval_env = make_eval_env_like(training)
    assert isinstance(eval_env, VecFrameStack) and eval_env.stacked_obs.n_stack == 3
    assert eval_env.stacked_obs.channels_first is False
    mirrored = eval_env.venv
    assert isinstance(mirrored, VecNormalize) and isinstance(mirrored.venv, DummyVecEnv)
    assert mirrored.training is False and mirrored.norm_reward is False and mirrored.norm_obs is True
    assert (mirrored.clip_obs, mirrored.gamma) == (5.0, 0.9)
    np.testing.assert_array_equal(mirrored.obs_rms.mean, normalize.obs_rms.mean)
    assert mirrored.obs_rms is not normalize.obs_rms
    assert eval_env.observation_space == training.observation_space


def test_eval_env_mirrors_transpose_image() -> None:
    training = VecTransposeImage(make_vec_env(TinyImageEnv, n_envs=2, seed=0))
    eval_env = make_eval_env_like(training)
    assert isinstance(eval_env, VecTransposeImage)
    assert eval_env.observation_space == training.observation_space
    assert eval_env.reset().shape == (1, 3, 8, 8)


def test_eval_env_like_atari_pipeline() -> None:
    pytest.importorskip("ale_py")
    training = VecTransposeImage(VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0), n_stack=4))
    eval_env = make_eval_env_like(training)
    # SB3's AtariWrapper records no arguments: the sub-env is copied, the vec wrappers mirrored
    assert type(eval_env.unwrapped.envs[0]).__name__ == "AtariWrapper"  # type: ignore[attr-defined]
    assert eval_env.observation_space == training.observation_space == spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert eval_env.reset().shape == (1, 4, 84, 84)


# ---- QValueBiasCallback ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("gamma, action_start", [(0.5, 0), (None, 0), (0.5, 3)])
def test_q_bias_tabular_by_hand(gamma: float | None, action_start: int) -> None:
    env = make_vec_env(ChainEnv, n_envs=1, seed=0, env_kwargs=dict(action_start=action_start))
    model = QLearning("TabularPolicy", env, gamma=0.9, seed=0)
    # Q(s, first) = s, Q(s, second) = 10 + s: the greedy action is the second (reward 1) in states 0, 1, 2
    model.policy.q_table.data[:] = th.tensor([[s, 10.0 + s] for s in range(4)], dtype=th.float64)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, gamma=gamma)
    callback.init_callback(model)
    assert callback.evaluate() == callback.last_q_bias_mean
    g = 0.9 if gamma is None else gamma
    bias = np.array([10 - (1 + g + g**2), 11 - (1 + g), 12 - 1])
    assert callback.last_q_bias_mean == pytest.approx(bias.mean(), abs=1e-12)
    assert callback.last_q_bias_std == pytest.approx(bias.std(), abs=1e-12)
    assert callback.last_q_mean == pytest.approx(11.0, abs=1e-12)
    np.testing.assert_allclose(callback.last_q_values, [10, 11, 12, 10, 11, 12])


@pytest.mark.parametrize("bootstrap_truncated", [False, True])
def test_q_bias_truncated_episodes(bootstrap_truncated: bool) -> None:
    """A time limit cuts the chain after 2 steps (state 2): cut there, or completed with gamma^(T - t) Q(s_2, a*)."""
    env = make_vec_env(
        ChainEnv, n_envs=1, seed=0, wrapper_class=gym.wrappers.TimeLimit, wrapper_kwargs=dict(max_episode_steps=2)
    )
    model = QLearning("TabularPolicy", env, gamma=0.5, seed=0)
    model.policy.q_table.data[:] = th.tensor([[s, 10.0 + s] for s in range(4)], dtype=th.float64)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, bootstrap_truncated=bootstrap_truncated)
    callback.init_callback(model)
    callback.evaluate()
    tail = 12.0 if bootstrap_truncated else 0.0  # Q(2, second action), the greedy one
    returns = np.array([1 + 0.5 * 1 + 0.25 * tail, 1 + 0.5 * tail])
    np.testing.assert_allclose(callback.last_returns, np.tile(returns, 2))
    assert callback.last_q_bias_mean == pytest.approx(np.mean([10, 11] - returns), abs=1e-12)


def test_q_bias_dqn_every_eval_freq_steps(tmp_path: Path) -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    # no gradient step (learning_starts), a linear Q-network set by hand: Q(s, .) = W s + b
    model = DQN("MlpPolicy", env, learning_starts=10_000, buffer_size=500, policy_kwargs=dict(net_arch=[]), seed=0)
    weight, bias = np.array([[0.0, 1.0, 0.0, 3.0], [0.0, -1.0, 0.0, -3.0]]), np.array([5.0, 4.0])
    set_linear(model.q_net.q_net[0], weight, bias)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    eval_env = logged_env(seed=1)
    callback = QValueBiasCallback(eval_freq=50, n_eval_episodes=3, eval_env=eval_env)
    model.learn(200, callback=callback)
    # 200 timesteps on 2 envs: 100 calls, an evaluation every 50
    assert callback.n_evaluations == 2

    def q_of_step(obs: np.ndarray, action: np.ndarray) -> float:
        q_values = weight @ obs + bias
        assert int(action) == int(np.argmax(q_values))  # greedy
        return float(q_values[int(action)])

    last = step_log(eval_env).finished()[-3:]
    assert_bias(callback, expected_bias(last, q_of_step))
    rows = [row for row in read_progress(tmp_path) if row["eval/q_bias_mean"]]
    assert [int(row["time/total_timesteps"]) for row in rows] == [100, 200]
    assert float(rows[-1]["eval/q_bias_mean"]) == pytest.approx(callback.last_q_bias_mean)
    assert float(rows[-1]["eval/q_mean"]) == pytest.approx(callback.last_q_mean)


def test_q_bias_qrdqn_uses_the_mean_of_the_quantiles() -> None:
    model = QRDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, buffer_size=100, seed=0,
                  policy_kwargs=dict(net_arch=[], n_quantiles=4))  # fmt: skip
    # quantiles of action a: c_a + (-3, -1, 1, 3), laid out (n_quantiles, n_actions)
    quantiles = np.array([2.0, 7.0])[None, :] + np.array([-3.0, -1.0, 1.0, 3.0])[:, None]
    set_linear(model.quantile_net.quantile_net[0], np.zeros((8, 4)), quantiles.reshape(-1))
    eval_env = logged_env(seed=0)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, eval_env=eval_env)
    callback.init_callback(model)
    callback.evaluate()
    assert callback.last_q_mean == pytest.approx(7.0)
    episodes = step_log(eval_env).finished()
    assert all(int(a) == 1 for e in episodes for a in e["actions"])
    assert_bias(callback, expected_bias(episodes, lambda obs, action: 7.0))


def test_q_bias_fqi_discrete() -> None:
    model = FQI("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]), seed=0)
    weight, bias = np.array([[0.0, 0.0, 2.0, 1.0], [0.0, 0.0, -2.0, -1.0]]), np.array([1.0, 3.0])
    set_linear(model.policy.q_net.q_net[0], weight, bias)
    eval_env = logged_env(seed=3)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, eval_env=eval_env)
    callback.init_callback(model)
    callback.evaluate()
    expected = expected_bias(step_log(eval_env).finished(), lambda obs, action: float((weight @ obs + bias)[int(action)]))
    assert_bias(callback, expected)


def test_q_bias_fqi_box_scales_the_actions() -> None:
    model = FQI("MlpPolicy", gym.make("Pendulum-v1", max_episode_steps=10), buffer_size=100, seed=0,
                policy_kwargs=dict(net_arch=[], cem_population=8, cem_iterations=2))  # fmt: skip
    # Q(s, a) = 1 + 2 * a_scaled, a_scaled = a / 2 in [-1, 1] (Pendulum's torque is in [-2, 2])
    set_linear(model.policy.q_net.q_networks[0][0], [0.0, 0.0, 0.0, 2.0], [1.0])
    eval_env = logged_env("Pendulum-v1", seed=0, max_episode_steps=10)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, eval_env=eval_env)
    callback.init_callback(model)
    callback.evaluate()
    episodes = step_log(eval_env).finished()
    assert len(callback.last_q_values) == 20
    assert_bias(callback, expected_bias(episodes, lambda obs, action: 1.0 + 2.0 * float(action[0]) / 2.0))
    # CEM maximises a Q increasing in the action: the torques are near the upper bound
    assert np.mean([a for e in episodes for a in e["actions"]]) > 1.0


def test_q_bias_a2c_uses_the_state_value() -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    # learning_rate=0: the critic V(s) = w.s + b stays as set
    model = A2C("MlpPolicy", env, n_steps=5, learning_rate=0.0, policy_kwargs=dict(net_arch=[]), seed=0)
    w, b = np.array([1.0, -2.0, 3.0, 0.5]), 4.0
    set_linear(model.policy.value_net, w, [b])
    eval_env = logged_env(seed=2)
    callback = QValueBiasCallback(eval_freq=10, n_eval_episodes=2, eval_env=eval_env)
    model.learn(40, callback=callback)
    assert callback.n_evaluations == 2
    np.testing.assert_array_equal(model.policy.value_net.weight.detach().numpy()[0], w.astype(np.float32))
    assert_bias(callback, expected_bias(step_log(eval_env).finished()[-2:], lambda obs, action: float(w @ obs + b)))


def test_q_bias_reinforce_value_baseline_and_unsupported_models() -> None:
    reinforce = REINFORCE("MlpPolicy", "CartPole-v1", baseline="value", policy_kwargs=dict(net_arch=[8]), seed=0)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=1)
    callback.init_callback(reinforce)
    assert np.isfinite(callback.evaluate())
    for model, name in [
        (REINFORCE("MlpPolicy", "CartPole-v1", baseline="mean", seed=0), "REINFORCE"),
        (TQC("MlpPolicy", "Pendulum-v1", buffer_size=100, seed=0), "TQC"),
    ]:
        with pytest.raises(ValueError, match=rf"does not support {name}: supported are DQN, QR-DQN, FQI"):
            model.learn(10, callback=QValueBiasCallback(eval_freq=5))


@pytest.mark.parametrize("algo_class", [SAC, TD3, DDPG])
def test_q_bias_continuous_critics_use_the_min(algo_class: type[BaseAlgorithm]) -> None:
    """SAC / TD3 / DDPG: the smallest critic, of the action scaled to [-1, 1] (the critics here see only the action)."""
    model = algo_class("MlpPolicy", "Pendulum-v1", buffer_size=100, seed=0, policy_kwargs=dict(net_arch=[]))
    n_critics = len(model.critic.q_networks)
    # Q_i(s, a) = c_i + 4 * scaled(a): the observation weights are zero; Pendulum's torques are in [-2, 2]
    for i, q_network in enumerate(model.critic.q_networks):
        set_linear(q_network[0], [0.0, 0.0, 0.0, 4.0], [3.0 + 2.0 * i])
    eval_env = logged_env("Pendulum-v1", seed=0, max_episode_steps=20)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, eval_env=eval_env)
    callback.init_callback(model)
    callback.evaluate()
    episodes = step_log(eval_env).finished()
    assert_bias(callback, expected_bias(episodes, lambda obs, action: 3.0 + 4.0 * float(action[0]) / 2.0), rel=1e-4)
    assert n_critics == (1 if algo_class is DDPG else 2)


def test_q_bias_compares_with_the_normalized_reward() -> None:
    training = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, seed=0), norm_reward=True, gamma=GAMMA)
    model = DQN("MlpPolicy", training, learning_starts=10_000, buffer_size=500, policy_kwargs=dict(net_arch=[]), seed=0)
    set_linear(model.q_net.q_net[0], np.zeros((2, 4)), [2.0, 2.0])
    callback = QValueBiasCallback(eval_freq=100, n_eval_episodes=2)
    model.learn(200, callback=callback)
    eval_env = callback.eval_env
    assert isinstance(eval_env, VecNormalize) and not eval_env.training and not eval_env.norm_reward
    # synced before the evaluation (the training statistics did not move after it: it ran at the last step)
    np.testing.assert_array_equal(eval_env.obs_rms.mean, training.obs_rms.mean)
    reward = float(np.clip(1.0 / np.sqrt(training.ret_rms.var + training.epsilon), -10, 10).astype(np.float32))
    assert abs(reward - 1.0) > 0.1
    lengths = eval_env.venv.envs[0].get_episode_lengths()[-2:]  # type: ignore[attr-defined]
    episodes = [dict(observations=[None] * n, actions=[0] * n, rewards=[reward] * n) for n in lengths]
    assert_bias(callback, expected_bias(episodes, lambda obs, action: 2.0))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(eval_freq=0), "Invalid eval_freq=0: expected an integer >= 1"),
        (dict(eval_freq=-5), "Invalid eval_freq=-5: expected an integer >= 1"),
        (dict(eval_freq=2.5), "Invalid eval_freq=2.5: expected an integer >= 1"),
        (dict(n_eval_episodes=0), "Invalid n_eval_episodes=0: expected an integer >= 1"),
        (dict(gamma=1.5), r"Invalid gamma=1.5: expected None or a float in \[0, 1\]"),
        (dict(eval_env="CartPole-v1"), "Invalid eval_env='CartPole-v1': expected a gym.Env, a VecEnv or None"),
    ],
)
def test_q_bias_bad_arguments(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        QValueBiasCallback(**kwargs)


def test_eval_callbacks_check_a_given_eval_env() -> None:
    model = DQN("MlpPolicy", "CartPole-v1", learning_starts=1000, buffer_size=100, seed=0)
    with pytest.raises(ValueError, match="action space"):
        model.learn(10, callback=QValueBiasCallback(eval_freq=5, eval_env=gym.make("Pendulum-v1")))
    normalized = DQN("MlpPolicy", VecNormalize(make_vec_env("CartPole-v1")), learning_starts=1000, buffer_size=100)
    with pytest.raises(ValueError, match="the eval env does not"):
        normalized.learn(10, callback=SolvedCallback(threshold=1, eval_freq=5, eval_env=gym.make("CartPole-v1")))


# ---- SolvedCallback -------------------------------------------------------------------------------------------------


def tiny_dqn(env: Any = "CartPole-v1") -> DQN:
    return DQN("MlpPolicy", env, learning_starts=10_000, buffer_size=500, policy_kwargs=dict(net_arch=[8]), seed=0)


@pytest.mark.parametrize("stop_training", [True, False])
def test_solved_records_the_first_timestep(tmp_path: Path, stop_training: bool) -> None:
    model = tiny_dqn()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = SolvedCallback(threshold=5, eval_freq=100, n_eval_episodes=2, stop_training=stop_training)
    model.learn(300, callback=callback)
    assert callback.solved_at == 100
    assert callback.last_mean_reward is not None and callback.last_mean_reward >= 5
    assert model.num_timesteps == (100 if stop_training else 300)
    logged = [int(row["eval/solved_at"]) for row in read_progress(tmp_path) if row.get("eval/solved_at")]
    # logged at every evaluation once solved
    assert logged == ([100] if stop_training else [100, 100, 100])


def test_solved_default_threshold_is_the_spec_reward_threshold() -> None:
    model = tiny_dqn()
    callback = SolvedCallback(eval_freq=50, n_eval_episodes=1, stop_training=True)
    model.learn(100, callback=callback)
    assert callback.reward_threshold == 475.0
    assert callback.solved_at is None and model.num_timesteps == 100
    with pytest.raises(ValueError, match="reward_threshold, but the training env has none: give threshold="):
        QLearning("TabularPolicy", make_vec_env(ChainEnv, n_envs=1)).learn(10, callback=SolvedCallback(eval_freq=5))


def test_solved_as_callback_after_eval_of_eval_callback() -> None:
    model = tiny_dqn()
    solved = SolvedCallback(threshold=5, stop_training=True)
    evaluation = EvalCallback(logged_env(), callback_after_eval=solved, eval_freq=50, n_eval_episodes=2, verbose=0)
    model.learn(500, callback=evaluation)
    assert solved.solved_at == 50 and model.num_timesteps == 50
    # the parent's evaluation, none of its own
    assert solved.eval_env is None
    assert solved.last_mean_reward == evaluation.last_mean_reward


def test_solved_bad_arguments() -> None:
    with pytest.raises(ValueError, match="Invalid threshold='high': expected None or a number"):
        SolvedCallback(threshold="high")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Invalid eval_freq=0: expected an integer >= 1"):
        SolvedCallback(eval_freq=0)


# ---- DatasetRecorderCallback ----------------------------------------------------------------------------------------


def _cartpole() -> VecEnv:
    return make_vec_env("CartPole-v1", n_envs=2, seed=0, wrapper_class=StepLog)


def _pendulum() -> VecEnv:
    return make_vec_env("Pendulum-v1", n_envs=2, seed=0, wrapper_class=StepLog, env_kwargs=dict(max_episode_steps=50))


def _grid_world() -> VecEnv:
    return make_vec_env("GridWorld-v0", n_envs=2, seed=0, wrapper_class=StepLog)


def _shifted_chain() -> VecEnv:
    # actions Discrete(2, start=5): the table's indices are shifted for the env
    return make_vec_env(ChainEnv, n_envs=2, seed=0, wrapper_class=StepLog, env_kwargs=dict(action_start=5))


NET = dict(policy_kwargs=dict(net_arch=[8]))
# name: (algorithm, env, hyperparameters, timesteps to learn, flush_every)
RECORDING_CASES: dict[str, tuple[Any, Any, dict[str, Any], int, int]] = {
    "a2c": (A2C, _cartpole, dict(NET, n_steps=5), 200, 10_000),
    "ppo-box": (PPO, _pendulum, dict(NET, n_steps=64, batch_size=64, n_epochs=1), 256, 64),
    "reinforce": (REINFORCE, _cartpole, dict(NET, n_episodes=2), 200, 10_000),
    "dqn": (DQN, _cartpole, dict(NET, learning_starts=100, buffer_size=500), 300, 20),
    "sac": (SAC, _pendulum, dict(NET, learning_starts=150, buffer_size=500), 200, 10_000),
    "fqi": (
        FQI,
        _cartpole,
        dict(NET, train_freq=100, n_iterations=1, gradient_steps=2, batch_size=16, buffer_size=500),
        300,
        10_000,
    ),
    "qlearning": (QLearning, _grid_world, {}, 300, 50),
    "qlearning-shifted": (QLearning, _shifted_chain, {}, 60, 10_000),
}


@pytest.mark.parametrize("name", list(RECORDING_CASES))
def test_recorder_records_every_transition(name: str) -> None:
    algo, make_env, hyperparameters, n_timesteps, flush_every = RECORDING_CASES[name]
    # (a copy: SB3 writes into policy_kwargs)
    model = algo("TabularPolicy" if algo is QLearning else "MlpPolicy", make_env(), seed=0, **copy.deepcopy(hyperparameters))
    dataset_id = f"test/{name}-v0"
    callback = DatasetRecorderCallback(dataset_id, flush_every=flush_every)
    model.learn(n_timesteps, callback=callback)
    recorded = assert_recorded_exactly(dataset_id, model.get_env(), model)
    n_steps = sum(len(episode) for episode in recorded)
    assert n_steps == model.num_timesteps == callback.n_steps_written >= n_timesteps
    assert len(recorded) == callback.n_episodes_written
    if flush_every < 100:
        assert callback.n_flushes >= 3
    import minari

    dataset = minari.load_dataset(dataset_id)
    assert dataset.storage.metadata["algorithm_name"] == type(model).__name__
    spec = model.get_env().get_attr("spec")[0]
    assert (dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None) == (spec.id if spec is not None else None)
    buffer = load_dataset(dataset_id, model.observation_space, model.action_space)
    assert buffer.size() == model.num_timesteps
    actions = np.concatenate([episode.actions for episode in recorded])
    if isinstance(model.action_space, spaces.Box):
        # the torques the env received, in its bounds [-2, 2] (not scaled to [-1, 1])
        assert np.abs(actions).max() <= 2.0 and np.abs(actions).max() > 1.0
    if name in ("a2c", "dqn"):
        terminated = [episode for episode in recorded if episode.terminations[-1]]
        assert len(terminated) >= 5
        for episode in terminated:
            # the terminal observation, not the reset one: out of CartPole's bounds
            x, theta = episode.observations[-1][0], episode.observations[-1][2]
            assert abs(x) > CARTPOLE_X_LIMIT or abs(theta) > CARTPOLE_THETA_LIMIT


def test_recorder_records_the_original_observations_and_rewards_of_vec_normalize() -> None:
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0, wrapper_class=StepLog), norm_reward=True)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.learn(128, callback=DatasetRecorderCallback("test/normalized-v0"))
    expected = {np.asarray(e["observations"][0], dtype=np.float32).tobytes(): e for e in logged_episodes(env)}
    recorded = dataset_episodes("test/normalized-v0")
    assert len(recorded) == len(expected) and sum(len(e) for e in recorded) == 128
    for episode in recorded:
        logged = expected[episode.observations[0].tobytes()]
        # the terminal observation is un-normalized (as SB3's replay buffer does), the others are the originals
        np.testing.assert_array_equal(episode.observations[:-1], np.array(logged["observations"][:-1]))
        np.testing.assert_allclose(episode.observations[-1], logged["observations"][-1], rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(episode.rewards, 1.0)
        np.testing.assert_array_equal(episode.actions, np.array(logged["actions"]))


def test_recorder_appends_on_a_second_learn_and_refuses_an_existing_id() -> None:
    env = make_vec_env("CartPole-v1", n_envs=1, seed=0, wrapper_class=StepLog)
    model = DQN(
        "MlpPolicy", env, learning_starts=1000, buffer_size=500, train_freq=1, policy_kwargs=dict(net_arch=[8]), seed=0
    )
    callback = DatasetRecorderCallback("test/twice-v0")
    model.learn(150, callback=callback)
    # a learn() that resets the env cuts the running episode, as the recorder does
    model.learn(150, callback=callback)
    assert_recorded_exactly("test/twice-v0", env, model)
    callback.on_training_end()  # the zoo calls it once more: nothing new
    assert callback.n_steps_written == 300
    model.learn(100, callback=callback, reset_num_timesteps=False)
    assert sum(len(episode) for episode in dataset_episodes("test/twice-v0")) == 400
    n_steps = len(step_log(env).episodes)
    with pytest.raises(ValueError, match="A local Minari dataset 'test/twice-v0' already exists"):
        model.learn(100, callback=DatasetRecorderCallback("test/twice-v0"))
    assert len(step_log(env).episodes) == n_steps + 1  # reset by learn(), never stepped


def test_fqi_learns_offline_from_a_ppo_recorded_dataset() -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    ppo = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, policy_kwargs=dict(net_arch=[8]), seed=0)
    ppo.learn(512, callback=DatasetRecorderCallback("cartpole/ppo-v0", flush_every=100))
    fqi = FQI("MlpPolicy", "CartPole-v1", dataset="cartpole/ppo-v0", n_iterations=1, gradient_steps=100, batch_size=32,
              policy_kwargs=dict(net_arch=[16]), seed=0)  # fmt: skip
    assert fqi.replay_buffer.size() == 512
    n_terminated = sum(bool(e.terminations[-1]) for e in dataset_episodes("cartpole/ppo-v0"))
    assert fqi.replay_buffer.dones.sum() == n_terminated > 0
    fqi.learn(300)
    assert fqi.num_timesteps == 300 and fqi._n_updates == 300
    assert np.isfinite(fqi.q_values(np.zeros((1, 4), dtype=np.float32))).all()


def test_recorder_refuses_what_it_cannot_record() -> None:
    with pytest.raises(ValueError, match="Invalid dataset_id='no id': expected"):
        DatasetRecorderCallback("no id")
    with pytest.raises(ValueError, match="Invalid flush_every=0: expected an integer >= 1"):
        DatasetRecorderCallback("test/x-v0", flush_every=0)
    buffer_model = DQN("MlpPolicy", "CartPole-v1", learning_starts=0, buffer_size=200, seed=0)
    buffer_model.learn(100)
    offline = FQI("MlpPolicy", "CartPole-v1", dataset=buffer_model.replay_buffer, gradient_steps=5, seed=0)
    with pytest.raises(ValueError, match="nothing to record: this FQI learns offline"):
        offline.learn(10, callback=DatasetRecorderCallback("test/offline-v0"))
    stacked = VecFrameStack(VecNormalize(make_vec_env("CartPole-v1")), n_stack=2)
    with pytest.raises(ValueError, match="VecFrameStack changes them on top of it"):
        PPO("MlpPolicy", stacked, n_steps=16, batch_size=16).learn(16, callback=DatasetRecorderCallback("test/stack-v0"))
    with pytest.raises(ValueError, match=r"per-step locals of a collection loop.*ARS does not fire"):
        ARS("LinearPolicy", "CartPole-v1", n_delta=1, seed=0).learn(100, callback=DatasetRecorderCallback("test/ars-v0"))


# ---- through the launcher: a yml `callback:` entry, stock DQN, A2C and PPO --------------------------------------------

ZOO_ALGOS = {
    # n_timesteps is a whole number of rollouts; the evaluations run at 500 and 1000 timesteps
    "dqn": dict(n_envs=1, n_timesteps=1000, learning_starts=100, buffer_size=1000, batch_size=32, train_freq=4),
    "a2c": dict(n_envs=2, n_timesteps=1000, n_steps=5),
    "ppo": dict(n_envs=2, n_timesteps=1024, n_steps=128, batch_size=64, n_epochs=2),
}


def _zoo_entry(algo: str) -> dict[str, Any]:
    entry = dict(ZOO_ALGOS[algo], policy="MlpPolicy", policy_kwargs="dict(net_arch=[16])")
    eval_freq = 500 // entry["n_envs"]
    entry["callback"] = [
        # first: the zoo calls callbacks[0].on_training_end() once more after learn()
        {"sb3_course.callbacks.DatasetRecorderCallback": {"dataset_id": f"cartpole/{algo}-v0", "flush_every": 200}},
        {"sb3_course.callbacks.QValueBiasCallback": {"eval_freq": eval_freq, "n_eval_episodes": 2}},
        {"sb3_course.callbacks.SolvedCallback": {"threshold": 5, "eval_freq": eval_freq, "n_eval_episodes": 2, "verbose": 1}},
    ]
    return entry


def _run_zoo(root: Path) -> dict[str, subprocess.CompletedProcess]:
    """One tiny ``sb3-course train`` run per algorithm, in parallel, with the three callbacks in its yml."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MINARI_DATASETS_PATH=str(root / "minari"))
    procs = {}
    for algo in ZOO_ALGOS:
        conf = root / f"{algo}.yml"
        conf.write_text(yaml.safe_dump({"CartPole-v1": _zoo_entry(algo)}))
        command = [sys.executable, "-m", "sb3_course", "train", "--algo", algo, "--env", "CartPole-v1", "--conf-file",
                   str(conf), "-f", str(root / "logs"), "--seed", "0", "--num-threads", "1", "--eval-freq", "-1"]  # fmt: skip
        procs[algo] = subprocess.Popen(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = {}
    for algo, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        runs[algo] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    return runs


def _table_values(stdout: str, key: str) -> list[float]:
    """The values of ``key`` in the logger's stdout tables (``|    key    | value |``)."""
    values = []
    for line in stdout.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0] == key:
            values.append(float(cells[1]))
    return values


def _monitor_lengths(run: Path) -> list[int]:
    lengths = []
    for path in sorted(run.glob("*.monitor.csv")):
        with open(path) as f:
            next(f)  # the json header
            lengths += [int(row["l"]) for row in csv.DictReader(f)]
    return lengths


def _check_zoo_run(algo: str, proc: subprocess.CompletedProcess, root: Path) -> None:
    assert proc.returncode == 0, f"--- {algo} stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"
    n_timesteps, n_envs = ZOO_ALGOS[algo]["n_timesteps"], ZOO_ALGOS[algo]["n_envs"]
    # QValueBiasCallback: two evaluations, logged with their timestep
    assert len(_table_values(proc.stdout, "q_bias_mean")) == 2, algo
    assert all(np.isfinite(_table_values(proc.stdout, "q_mean"))), algo
    # SolvedCallback: solved at the first evaluation (any CartPole episode lasts more than 5 steps)
    assert "Solved at num_timesteps=500: mean reward" in proc.stdout, algo
    assert _table_values(proc.stdout, "solved_at") == [500.0, 500.0], algo
    # DatasetRecorderCallback: every transition of every env, the completed episodes as the Monitor files saw them
    recorded = dataset_episodes(f"cartpole/{algo}-v0")
    assert sum(len(episode) for episode in recorded) == n_timesteps, algo
    completed = [len(episode) for episode in recorded if episode.terminations[-1]]
    assert all(len(episode) < 500 for episode in recorded)  # no time-limit truncation: the rest was cut by the end
    assert sorted(completed) == sorted(_monitor_lengths(root / "logs" / algo / "CartPole-v1_1")), algo
    assert len(completed) > 10 and 1 <= len(recorded) - len(completed) <= n_envs, algo
    import minari

    assert minari.load_dataset(f"cartpole/{algo}-v0").storage.metadata["algorithm_name"] == algo.upper()
    cartpole = gym.make("CartPole-v1")
    assert load_dataset(f"cartpole/{algo}-v0", cartpole.observation_space, cartpole.action_space).size() == n_timesteps


def test_launcher_runs_the_callbacks_from_a_yml_entry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # one test for the three runs: under xdist they run once, in parallel
    runs = _run_zoo(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for algo, proc in runs.items():
        _check_zoo_run(algo, proc, tmp_path)
