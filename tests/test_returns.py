"""Returns oracle: the returns, baselines and advantages REINFORCE uses, against values worked out by hand."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from helpers.envs import NeverEndingEnv
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import REINFORCE
from sb3_course.common.episodes import Episode
from sb3_course.common.returns import discount_cumsum, monte_carlo_returns

GAMMA = 0.5


class ChainEnv(gym.Env):
    """Deterministic chain: observation = step index, rewards 1, 2, 3, then termination (actions are ignored)."""

    observation_space = spaces.Box(0.0, 10.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)
    rewards = (1.0, 2.0, 3.0)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], dtype=np.float32), {}

    def step(self, action):
        reward = self.rewards[self.t]
        self.t += 1
        return np.array([self.t], dtype=np.float32), reward, self.t == len(self.rewards), False, {}


def chain_episode(terminated: bool) -> Episode:
    return Episode(
        observations=np.array([[0.0], [1.0], [2.0]], dtype=np.float32),
        actions=np.array([0, 1, 0]),
        rewards=np.array([1.0, 2.0, 3.0], dtype=np.float32),
        terminated=terminated,
        final_observation=np.array([3.0], dtype=np.float32),
    )


def make_model(baseline: str, reward_to_go: bool, **kwargs) -> REINFORCE:
    return REINFORCE(
        "MlpPolicy",
        make_vec_env(ChainEnv, n_envs=1, seed=0),
        gamma=GAMMA,
        baseline=baseline,
        reward_to_go=reward_to_go,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
        device="cpu",
        **kwargs,
    )


def critic(model: REINFORCE, observations: list[float]) -> np.ndarray:
    with th.no_grad():
        return model.policy.predict_values(th.tensor(observations, dtype=th.float32).reshape(-1, 1)).numpy()


def test_discount_cumsum():
    # y_t = x_t + 0.5 y_{t+1}
    np.testing.assert_allclose(discount_cumsum(np.array([1.0, 2.0, 3.0]), 0.5), [2.75, 3.5, 3.0])
    np.testing.assert_allclose(discount_cumsum(np.array([1.0, 1.0]), 1.0), [2.0, 1.0])


def test_monte_carlo_returns_bootstrap():
    # G_t + gamma^(T - t) V(s_T): 2.75 + 0.125 * 8, 3.5 + 0.25 * 8, 3 + 0.5 * 8
    np.testing.assert_allclose(monte_carlo_returns(np.array([1.0, 2.0, 3.0]), GAMMA, True, 8.0), [3.75, 5.5, 7.0])
    np.testing.assert_allclose(monte_carlo_returns(np.array([1.0, 2.0, 3.0]), GAMMA, False, 8.0), [3.75] * 3)


# hand-computed for rewards 1, 2, 3 and gamma 0.5
REWARD_TO_GO = np.array([2.75, 3.5, 3.0])
WHOLE_TRAJECTORY = np.array([2.75, 2.75, 2.75])


@pytest.mark.parametrize("reward_to_go", [True, False])
@pytest.mark.parametrize("terminated", [True, False])
def test_no_baseline(reward_to_go: bool, terminated: bool):
    model = make_model("none", reward_to_go)
    batch = model.make_batch([chain_episode(terminated)])
    # without a critic a truncated episode is treated as if it had ended: same returns either way
    expected = REWARD_TO_GO if reward_to_go else WHOLE_TRAJECTORY
    np.testing.assert_allclose(batch.returns.numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(batch.baselines.numpy(), 0.0)
    np.testing.assert_allclose(batch.advantages.numpy(), expected, rtol=1e-6)


@pytest.mark.parametrize("reward_to_go", [True, False])
def test_mean_baseline(reward_to_go: bool):
    model = make_model("mean", reward_to_go, baseline_decay=0.75)
    expected = REWARD_TO_GO if reward_to_go else WHOLE_TRAJECTORY
    batch_mean = expected.mean()
    # first batch: b is initialised with the batch's own mean
    first = model.make_batch([chain_episode(True)])
    np.testing.assert_allclose(first.baselines.numpy(), batch_mean, rtol=1e-6)
    np.testing.assert_allclose(first.advantages.numpy(), expected - batch_mean, rtol=1e-6)
    # second batch of two episodes: b from earlier batches only, then b <- 0.75 b + 0.25 mean
    second = model.make_batch([chain_episode(True), chain_episode(True)])
    np.testing.assert_allclose(second.baselines.numpy(), batch_mean, rtol=1e-6)
    assert model.mean_baseline == pytest.approx(batch_mean)
    model.mean_baseline = 10.0
    third = model.make_batch([chain_episode(True)])
    np.testing.assert_allclose(third.advantages.numpy(), expected - 10.0, rtol=1e-6)
    assert model.mean_baseline == pytest.approx(0.75 * 10.0 + 0.25 * batch_mean)


@pytest.mark.parametrize("reward_to_go", [True, False])
@pytest.mark.parametrize("terminated", [True, False])
def test_value_baseline(reward_to_go: bool, terminated: bool):
    model = make_model("value", reward_to_go)
    values = critic(model, [0.0, 1.0, 2.0])
    last_value = 0.0 if terminated else critic(model, [3.0])[0]
    # G_t plus gamma^(T - t) V(s_T) when the time limit cut the episode (truncation is not termination)
    bootstrap = last_value * np.array([0.125, 0.25, 0.5])
    value_targets = REWARD_TO_GO + bootstrap
    expected = value_targets if reward_to_go else np.full(3, value_targets[0])
    # V(s_t) with the reward-to-go; the whole return R(tau) gets the expected whole return V(s_0)
    baselines = values if reward_to_go else np.full(3, values[0])
    batch = model.make_batch([chain_episode(terminated)])
    np.testing.assert_allclose(batch.returns.numpy(), expected, rtol=1e-5)
    np.testing.assert_allclose(batch.value_targets.numpy(), value_targets, rtol=1e-5)
    np.testing.assert_allclose(batch.baselines.numpy(), baselines, rtol=1e-5)
    np.testing.assert_allclose(batch.advantages.numpy(), expected - baselines, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_normalized_advantages(baseline: str):
    model = make_model(baseline, True, normalize_advantage=True)
    batch = model.make_batch([chain_episode(True), chain_episode(False)])
    advantages = batch.advantages.numpy()
    assert advantages.mean() == pytest.approx(0.0, abs=1e-6)
    assert advantages.std() == pytest.approx(1.0, abs=1e-4)


def test_rollout_episodes_match_env():
    """The episodes collected from the env hold s_0..s_{T-1}, the rewards, s_T and the termination flag."""
    model = make_model("none", True, n_episodes=2)
    model.learn(6)
    # 2 episodes of 3 steps: collected, then consumed by the update
    assert model.num_timesteps == 6
    assert model.rollout_buffer.n_finished == 0
    assert model.rollout_buffer.n_pending_steps == 0
    callback = model._init_callback(None)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, 0)
    episodes = model.rollout_buffer.pop_finished()
    assert len(episodes) == 2
    for episode in episodes:
        np.testing.assert_array_equal(episode.observations.ravel(), [0.0, 1.0, 2.0])
        np.testing.assert_array_equal(episode.rewards, [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(episode.final_observation, [3.0])
        assert episode.terminated


def test_truncated_rollout_is_flagged():
    env = make_vec_env(lambda: TimeLimit(ChainEnv(), max_episode_steps=2), n_envs=1)
    model = REINFORCE("MlpPolicy", env, gamma=GAMMA, baseline="value", n_episodes=1, policy_kwargs=dict(net_arch=[8]))
    model._setup_learn(10)
    model.collect_rollouts(model.env, model._init_callback(None), model.rollout_buffer, 0)
    (episode,) = model.rollout_buffer.pop_finished()
    assert episode.truncated
    np.testing.assert_array_equal(episode.final_observation, [2.0])
    batch = model.make_batch([episode])
    # r_1 + gamma V(s_2): the cut-off is bootstrapped with the critic
    assert batch.returns[1].item() == pytest.approx(2.0 + GAMMA * critic(model, [2.0])[0], rel=1e-5)


def test_infinite_horizon_value_baseline():
    """Never-terminating env cut by TimeLimit: the critic learns 1 / (1 - gamma), the infinite-horizon value."""
    gamma = 0.9
    env = make_vec_env(lambda: TimeLimit(NeverEndingEnv(), max_episode_steps=20), n_envs=2, seed=0)
    model = REINFORCE(
        "MlpPolicy",
        env,
        gamma=gamma,
        baseline="value",
        n_episodes=2,
        vf_learning_rate=3e-2,
        n_value_epochs=20,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
    )
    model.learn(3000)
    value = critic(model, [0.0])[0]
    # within 5% of the infinite-horizon value 10 (the finite-horizon one from s_0 would be 8.78)
    assert value == pytest.approx(1.0 / (1.0 - gamma), rel=0.05)


def test_infinite_horizon_without_value_baseline():
    """Without a critic nothing is bootstrapped: the returns are those of a 20-step episode (documented)."""
    gamma = 0.9
    env = make_vec_env(lambda: TimeLimit(NeverEndingEnv(), max_episode_steps=20), n_envs=1, seed=0)
    model = REINFORCE("MlpPolicy", env, gamma=gamma, baseline="none", n_episodes=1, seed=0)
    model._setup_learn(100)
    model.collect_rollouts(model.env, model._init_callback(None), model.rollout_buffer, 0)
    (episode,) = model.rollout_buffer.pop_finished()
    assert episode.truncated and len(episode) == 20
    returns = model.make_batch([episode]).returns.numpy()
    # (1 - gamma^(T - t)) / (1 - gamma): 8.784 at t = 0, 1 at the last step
    np.testing.assert_allclose(returns, (1 - gamma ** np.arange(20, 0, -1)) / (1 - gamma), rtol=1e-5)
