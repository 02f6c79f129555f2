"""
Fitted Q Evaluation against the exact ``Q^pi`` of ``planning.policy_evaluation``, on a dataset holding every outcome of
every (s, a) in proportion to its probability: FrozenLake-v1 (both slippery modes, Discrete observations) with FQE's
defaults, and GridWorld-v0 with one-hot observations and a linear Q-network; each with a greedy policy (QLearning's,
DQN's) and a stochastic one (PPO's softmax); and the dataset's episode starts, the bootstrap CI, saved models and
Box actions.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN, PPO, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.envs import IdentityEnvBox
from stable_baselines3.common.utils import ConstantSchedule

import sb3_course.envs  # noqa: F401  (registers GridWorld-v0)
from sb3_course import FQE, QLearning
from sb3_course.offline.fqe import episode_starts
from sb3_course.planning import TabularMDP, policy_evaluation
from sb3_course.planning.dynamic_programming import q_from_v
from sb3_course.wrappers import OneHotObservation

GAMMA = 0.9
# copies of each (s, a): an outcome of probability p appears p * COPIES times (1/3 -> 2, 1 -> 6)
COPIES = 6
# a linear Q-network on one-hot observations (a table), with Adam's step size for GridWorld's values (0 to -10)
FIT: dict[str, Any] = dict(
    gamma=GAMMA, n_iterations=100, gradient_steps=60, final_batch_size=None, learning_rate=0.05, net_arch=[], seed=0
)


def exact_dataset(env: gym.Env, one_hot: bool = True) -> ReplayBuffer:
    """Every outcome ``(p, s', r, terminated)`` of every ``P[s][a]``, ``p * COPIES`` times: the empirical MDP is the MDP."""
    table = env.unwrapped.P  # type: ignore[attr-defined]
    n_states = env.unwrapped.observation_space.n  # type: ignore[attr-defined]
    rows = []
    for s, actions in table.items():
        for a, outcomes in actions.items():
            copies = [round(p * COPIES) for p, *_ in outcomes]
            assert sum(copies) == COPIES and np.allclose([p * COPIES for p, *_ in outcomes], copies)
            for (_, next_s, r, terminated), n in zip(outcomes, copies, strict=True):
                rows += [(s, a, r, next_s, terminated)] * n
    obs_space = spaces.Box(0.0, 1.0, (n_states,), np.float32) if one_hot else spaces.Discrete(n_states)
    buffer = ReplayBuffer(len(rows), obs_space, spaces.Discrete(4), device="cpu", n_envs=1)
    s, a, r, next_s, terminated = (np.array(column) for column in zip(*rows, strict=True))
    encode = np.eye(n_states, dtype=np.float32) if one_hot else np.arange(n_states).reshape(-1, 1)
    buffer.observations[:, 0] = encode[s]
    buffer.next_observations[:, 0] = encode[next_s]
    buffer.actions[:, 0, 0] = a
    buffer.rewards[:, 0] = r
    buffer.dones[:, 0] = terminated
    buffer.full, buffer.pos = True, 0
    return buffer


def fqe_state_values(fqe: FQE, n_states: int, policy: np.ndarray) -> np.ndarray:
    """``V(s) = sum_a pi(a|s) Q(s, a)`` from ``fqe.q_values``, for every state."""
    states = np.repeat(np.eye(n_states, dtype=np.float32), 4, axis=0)
    q = fqe.q_values(states, np.tile(np.arange(4), n_states)).reshape(n_states, 4)
    return (policy * q).sum(axis=1)


def greedy_qlearning(env: gym.Env) -> tuple[QLearning, np.ndarray]:
    """QLearning after 2000 steps and its greedy policy, one-hot ``(n_states, 4)``."""
    model = QLearning("TabularPolicy", env, gamma=GAMMA, seed=0)
    model.learn(2000)
    states = np.arange(env.observation_space.n)  # type: ignore[attr-defined]
    return model, np.eye(4)[model.predict(states, deterministic=True)[0]]


def softmax_ppo(env: gym.Env, obs: np.ndarray) -> tuple[PPO, np.ndarray]:
    """An untrained PPO whose action head is redrawn far from uniform, and its ``pi(a|s)`` at ``obs``."""
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    action_net = model.policy.action_net
    assert isinstance(action_net, th.nn.Linear)
    with th.no_grad():
        action_net.weight.copy_(3.0 * th.randn(action_net.weight.shape, generator=th.Generator().manual_seed(0)))
        distribution = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0]).distribution
        policy = distribution.probs.numpy()  # type: ignore[union-attr]
    assert policy.min() < 0.1 and policy.max() > 0.5
    return model, policy


@pytest.mark.parametrize("slippery", [True, False])
@pytest.mark.parametrize("kind", ["greedy", "stochastic"])
def test_fqe_defaults_are_policy_evaluation(slippery, kind):
    """
    FQE with its defaults (only gamma and the seed given), raw Discrete observations: within 0.02 of ``Q^pi`` on every
    (s, a), as in benchmarks/fqe_defaults.py (the old constant learning rate and fixed batch left 0.04 to 0.05).
    """
    env = gym.make("FrozenLake-v1", is_slippery=slippery)
    mdp = TabularMDP.from_env(env)
    states = np.arange(mdp.n_states)
    model, policy = greedy_qlearning(env) if kind == "greedy" else softmax_ppo(env, states)
    fqe = FQE(model, exact_dataset(env, one_hot=False), gamma=GAMMA, seed=0)
    assert fqe.n_iterations == 50  # five horizons of 1 / (1 - gamma) = 10 backups
    result = fqe.fit()
    expected = policy_evaluation(mdp, policy, GAMMA)
    q = fqe.q_values(np.repeat(states, 4), np.tile(np.arange(4), mdp.n_states)).reshape(mdp.n_states, 4)
    np.testing.assert_allclose(q, q_from_v(mdp, expected, GAMMA), atol=0.02)
    np.testing.assert_allclose(fqe.state_values(states.reshape(-1, 1)), expected, atol=0.02)
    # the estimate is the mean of V^pi over the dataset's episode starts
    starts = episode_starts(fqe.buffer)
    assert result.n_episodes == len(starts)
    assert result.value == pytest.approx(fqe.state_values(fqe.buffer.observations[starts, 0]).mean(), abs=1e-5)
    assert result.ci[0] <= result.value <= result.ci[1]


@pytest.mark.parametrize("kind", ["greedy", "stochastic"])
def test_fqe_is_policy_evaluation_on_one_hot_observations(kind):
    """GridWorld-v0 through ``OneHotObservation``: a linear Q-network is a table, the policy a DQN's or a PPO's."""
    env = OneHotObservation(gym.make("GridWorld-v0"))
    mdp = TabularMDP.from_env(env)
    eye = np.eye(mdp.n_states, dtype=np.float32)
    if kind == "greedy":
        model = DQN("MlpPolicy", env, learning_starts=0, seed=0)  # its untrained greedy policy: deterministic
        policy = np.eye(4)[model.predict(eye, deterministic=True)[0]]
    else:
        model, policy = softmax_ppo(env, eye)
    fqe = FQE(model, exact_dataset(env), **FIT)
    fqe.fit()
    expected = policy_evaluation(mdp, policy, GAMMA)
    np.testing.assert_allclose(fqe_state_values(fqe, mdp.n_states, policy), expected, atol=0.02)
    np.testing.assert_allclose(fqe.state_values(eye), expected, atol=0.02)


class RecordingFQE(FQE):
    """FQE that records the learning rate and the batch size of each iteration's regression."""

    def regress(self, targets: th.Tensor, batch_size: int, when: str) -> None:
        self.schedule = [*getattr(self, "schedule", []), (self.optimizer.param_groups[0]["lr"], batch_size)]
        super().regress(targets, batch_size, when)


def test_learning_rate_decays_and_batch_grows_over_the_iterations():
    """A float rate decays linearly over the K iterations, the batch grows to ``final_batch_size``; a schedule is kept."""
    env = gym.make("FrozenLake-v1")
    model = QLearning("TabularPolicy", env, seed=0)
    buffer = exact_dataset(env, one_hot=False)
    fqe = RecordingFQE(model, buffer, gamma=0.5, n_iterations=4, gradient_steps=1, seed=0)
    fqe.fit()
    np.testing.assert_allclose(fqe.schedule, [(1e-3, 256), (7.5e-4, 512), (5e-4, 768), (2.5e-4, 1024)])
    constant = RecordingFQE(model, buffer, gamma=0.5, n_iterations=3, gradient_steps=1, final_batch_size=None,
                            learning_rate=ConstantSchedule(0.01))  # fmt: skip
    constant.fit()
    assert constant.schedule == [(0.01, 256)] * 3
    assert FQE(model, buffer, gamma=0.99).n_iterations == 500  # five horizons
    with pytest.raises(ValueError, match=r"n_iterations=None with gamma=1.0"):
        FQE(model, buffer, gamma=1.0)
    with pytest.raises(ValueError, match=r"final_batch_size=0.*integer >= 1"):
        FQE(model, buffer, final_batch_size=0)


def test_epsilon_mixes_the_greedy_policy_with_uniform():
    env = OneHotObservation(gym.make("FrozenLake-v1", is_slippery=False))
    model = DQN("MlpPolicy", env, learning_starts=0, seed=0)
    fqe = FQE(model, exact_dataset(env), epsilon=0.2, **FIT)
    eye = np.eye(16, dtype=np.float32)
    expected = 0.8 * np.eye(4)[model.predict(eye, deterministic=True)[0]] + 0.05
    np.testing.assert_allclose(fqe.policy_of(eye), expected, atol=1e-6)


def test_episode_starts_of_a_replay_buffer():
    """The oldest transition of each env, and each one after a done or a timeout; a full buffer starts at pos."""
    buffer = ReplayBuffer(10, spaces.Box(-1, 1, (1,)), spaces.Discrete(2), device="cpu", n_envs=2)
    dones = np.array([[0, 1], [1, 0], [0, 0], [0, 1], [0, 0]], dtype=np.float32)
    timeouts = np.zeros_like(dones)
    timeouts[2, 0] = 1.0
    buffer.dones[:], buffer.timeouts[:] = dones, timeouts  # type: ignore[misc]
    buffer.pos = 4  # not full: steps 0..3
    np.testing.assert_array_equal(episode_starts(buffer), [0, 1, 3, 4, 6])  # flat index = step * n_envs + env
    buffer.full = True  # full: the oldest step is pos = 4, then 0, 1, 2, 3
    np.testing.assert_array_equal(episode_starts(buffer), [3, 4, 6, 8, 9])


def test_saved_model_and_bootstrap_ci(tmp_path):
    """A saved zip is loaded (without un-pickling); several distinct start values give a CI around the mean."""
    env = OneHotObservation(gym.make("GridWorld-v0"))
    PPO("MlpPolicy", env, seed=0).save(tmp_path / "ppo.zip")
    buffer = exact_dataset(env)
    fqe = FQE(str(tmp_path / "ppo.zip"), buffer, algo="ppo", **{**FIT, "n_iterations": 5})
    result = fqe.fit()
    assert isinstance(fqe.model, PPO)
    assert result.n_episodes > 2 and result.ci[0] < result.value < result.ci[1]


def test_box_actions_smoke():
    """Box actions: the deterministic action and the mean over sampled ones, scaled to [-1, 1] as the buffer holds them."""
    env = IdentityEnvBox(low=-2.0, high=2.0, ep_length=10)
    model = TD3("MlpPolicy", env, learning_starts=50, seed=0)
    model.learn(100)
    fqe = FQE(model, model.replay_buffer, gamma=0.5, n_iterations=3, gradient_steps=20, net_arch=[16], seed=0)
    result = fqe.fit()
    assert np.isfinite(result.value)
    obs = model.replay_buffer.observations[:4, 0]
    scaled = fqe.policy_of(obs)
    assert scaled.shape == (4, 1, 1) and np.all(np.abs(scaled) <= 1.0)
    np.testing.assert_allclose(scaled[:, 0], model.policy.scale_action(model.predict(obs, deterministic=True)[0]), atol=1e-6)
    assert fqe.q_values(obs, model.predict(obs, deterministic=True)[0]).shape == (4,)
    sampled = FQE(model, model.replay_buffer, n_action_samples=3, net_arch=[16], seed=0)
    assert sampled.policy_of(obs).shape == (4, 3, 1)


def test_evaluate_offline_command(tmp_path, monkeypatch, capsys):
    """`sb3-course evaluate-offline`: each model's FQE beside its Monte-Carlo return, the ranking and Spearman's rho."""
    from sb3_course.launcher import main
    from sb3_course.offline.collect import collect_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    collect_dataset("CartPole-v1", "test/fqe-random-v0", 300, seed=0)
    paths = []
    for seed in range(3):
        PPO("MlpPolicy", "CartPole-v1", seed=seed).save(tmp_path / f"ppo{seed}.zip")
        paths.append(str(tmp_path / f"ppo{seed}.zip"))
    common = ["--dataset", "test/fqe-random-v0", "--n-iterations", "2", "--gradient-steps", "5", "--net-arch", "16"]
    main(["evaluate-offline", "--algo", "ppo", "--model", *paths, *common, "--env", "CartPole-v1", "--eval-episodes", "3"])
    out = capsys.readouterr().out
    assert out.count(": FQE ") == 3 and out.count("| Monte-Carlo ") == 3
    assert "Ranking by FQE (best first): " in out and "Spearman rank correlation" in out
    main(["evaluate-offline", "--model", paths[0], *common, "--deterministic"])
    out = capsys.readouterr().out
    assert "FQE " in out and "Monte-Carlo" not in out and "Ranking" not in out
