"""
``QValueBiasCallback``: the bias ``Q(s_t, a_t) - G_t`` of a model's value estimate against the discounted returns
its greedy policy obtained, checked by hand for each kind of value estimate (our tabular methods, FQI and REINFORCE,
SB3's DQN, QR-DQN, A2C, SAC, TD3 and DDPG).
"""

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers.callbacks import read_progress
from helpers.envs import RewardedChainEnv, logged_env, step_log
from helpers.networks import set_linear
from sb3_contrib import QRDQN, TQC
from stable_baselines3 import A2C, DDPG, DQN, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

from sb3_course import FQI, REINFORCE, QLearning
from sb3_course.callbacks import QValueBiasCallback

GAMMA = 0.99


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


@pytest.mark.parametrize("gamma, action_start", [(0.5, 0), (None, 0), (0.5, 3)])
def test_q_bias_tabular_by_hand(gamma: float | None, action_start: int) -> None:
    env = make_vec_env(RewardedChainEnv, n_envs=1, seed=0, env_kwargs=dict(action_start=action_start))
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
        RewardedChainEnv,
        n_envs=1,
        seed=0,
        # (SB3 types wrapper_class without the wrapper_kwargs it is called with)
        wrapper_class=gym.wrappers.TimeLimit,  # type: ignore[arg-type]
        wrapper_kwargs=dict(max_episode_steps=2),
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
    model: Any = FQI("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]), seed=0)
    weight, bias = np.array([[0.0, 0.0, 2.0, 1.0], [0.0, 0.0, -2.0, -1.0]]), np.array([1.0, 3.0])
    set_linear(model.policy.q_net.q_net[0], weight, bias)
    eval_env = logged_env(seed=3)
    callback = QValueBiasCallback(eval_freq=1, n_eval_episodes=2, eval_env=eval_env)
    callback.init_callback(model)
    callback.evaluate()
    expected = expected_bias(step_log(eval_env).finished(), lambda obs, action: float((weight @ obs + bias)[int(action)]))
    assert_bias(callback, expected)


def test_q_bias_fqi_box_scales_the_actions() -> None:
    model: Any = FQI("MlpPolicy", gym.make("Pendulum-v1", max_episode_steps=10), buffer_size=100, seed=0,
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
def test_q_bias_continuous_critics_use_the_min(algo_class: Any) -> None:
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
    assert isinstance(eval_env.obs_rms, RunningMeanStd) and isinstance(training.obs_rms, RunningMeanStd)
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
