"""
Fitted Q Evaluation against the exact ``V^pi`` of ``planning.policy_evaluation``: FrozenLake-v1 (both slippery modes)
and GridWorld-v0 with one-hot observations, a dataset holding every outcome of every (s, a) in proportion to its
probability, a greedy policy (DQN's, QLearning's) and a stochastic one (PPO's softmax); and the dataset's episode
starts, the bootstrap CI, saved models and Box actions.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN, PPO, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.envs import IdentityEnvBox

import sb3_course.envs  # noqa: F401  (registers GridWorld-v0)
from sb3_course import FQE, QLearning
from sb3_course.offline.fqe import episode_starts
from sb3_course.planning import TabularMDP, policy_evaluation
from sb3_course.wrappers import OneHotObservation

GAMMA = 0.9
# Adam's step size: small for FrozenLake's small values (0 to 0.6) and stochastic outcomes, larger for GridWorld's
# (0 to -10, deterministic)
LEARNING_RATES = {"FrozenLake-slippery": 1e-3, "FrozenLake-deterministic": 1e-3, "GridWorld": 0.05}
# copies of each (s, a): an outcome of probability p appears p * COPIES times (1/3 -> 2, 1 -> 6)
COPIES = 6
ENVS = {
    "FrozenLake-slippery": lambda: gym.make("FrozenLake-v1", is_slippery=True),
    "FrozenLake-deterministic": lambda: gym.make("FrozenLake-v1", is_slippery=False),
    "GridWorld": lambda: gym.make("GridWorld-v0"),
}
FIT = dict(gamma=GAMMA, n_iterations=100, gradient_steps=60, batch_size=256, learning_rate=1e-3, net_arch=[], seed=0)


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


@pytest.mark.parametrize("env_name", list(ENVS))
@pytest.mark.parametrize("kind", ["greedy", "stochastic"])
def test_fqe_is_policy_evaluation(env_name, kind):
    env = OneHotObservation(ENVS[env_name]())
    mdp = TabularMDP.from_env(env)
    eye = np.eye(mdp.n_states, dtype=np.float32)
    if kind == "greedy":
        model = DQN("MlpPolicy", env, learning_starts=0, seed=0)  # its untrained greedy policy: deterministic
        policy = np.eye(4)[model.predict(eye, deterministic=True)[0]]
    else:
        model = PPO("MlpPolicy", env, seed=0)
        with th.no_grad():
            model.policy.action_net.weight.normal_(0.0, 3.0)  # far from uniform
            policy = model.policy.get_distribution(th.as_tensor(eye)).distribution.probs.numpy()
        assert policy.min() < 0.1 and policy.max() > 0.5
    fqe = FQE(model, exact_dataset(env), **{**FIT, "learning_rate": LEARNING_RATES[env_name]})  # type: ignore[arg-type]
    result = fqe.fit()
    expected = policy_evaluation(mdp, policy, GAMMA)
    np.testing.assert_allclose(fqe_state_values(fqe, mdp.n_states, policy), expected, atol=0.02)
    np.testing.assert_allclose(fqe.state_values(eye), expected, atol=0.02)
    # the estimate is the mean of V^pi over the dataset's episode starts
    starts = episode_starts(fqe.buffer)
    assert result.n_episodes == len(starts)
    assert result.value == pytest.approx(fqe.state_values(fqe.buffer.observations[starts, 0]).mean(), abs=1e-5)
    assert result.ci[0] <= result.value <= result.ci[1]


def test_fqe_of_a_tabular_model_on_discrete_observations():
    """QLearning's greedy policy (its table), on the raw Discrete observations (the Q-network one-hot encodes them)."""
    env = gym.make("FrozenLake-v1", is_slippery=True)
    model = QLearning("TabularPolicy", env, gamma=GAMMA, seed=0)
    model.learn(2000)
    mdp = TabularMDP.from_env(env)
    greedy = model.predict(np.arange(mdp.n_states), deterministic=True)[0]
    fqe = FQE(model, exact_dataset(env, one_hot=False), **FIT)  # type: ignore[arg-type]
    fqe.fit()
    values = fqe.state_values(np.arange(mdp.n_states).reshape(-1, 1))
    np.testing.assert_allclose(values, policy_evaluation(mdp, greedy, GAMMA), atol=0.02)


def test_epsilon_mixes_the_greedy_policy_with_uniform():
    env = OneHotObservation(gym.make("FrozenLake-v1", is_slippery=False))
    model = DQN("MlpPolicy", env, learning_starts=0, seed=0)
    fqe = FQE(model, exact_dataset(env), epsilon=0.2, **FIT)  # type: ignore[arg-type]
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
    fqe = FQE(str(tmp_path / "ppo.zip"), buffer, algo="ppo", **{**FIT, "n_iterations": 5})  # type: ignore[arg-type]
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
    from sb3_course.cli import main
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
