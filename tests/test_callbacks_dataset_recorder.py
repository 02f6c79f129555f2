"""
``DatasetRecorderCallback``: every transition an algorithm collects (ours and SB3's, on- and off-policy), written to
a local Minari dataset, exactly as the envs ran it; the dataset then trains FQI offline. Minari datasets live in a
temporary ``MINARI_DATASETS_PATH``.
"""

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import TABULAR
from helpers.envs import RewardedChainEnv, StepLog, dataset_episodes, logged_episodes, step_log
from sb3_contrib import ARS
from stable_baselines3 import A2C, DQN, PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecNormalize

from sb3_course import FQI, REINFORCE, SARSA, ExpectedSARSA, QLearning
from sb3_course.callbacks import DatasetRecorderCallback
from sb3_course.offline.datasets import load_dataset

CARTPOLE_X_LIMIT, CARTPOLE_THETA_LIMIT = 2.4, 12 * 2 * np.pi / 360


@pytest.fixture(autouse=True)
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _canonical(observations, actions, rewards, terminated, truncated, model) -> tuple:
    obs_dtype, action_dtype = model.observation_space.dtype, model.action_space.dtype
    return (
        np.asarray(observations, dtype=obs_dtype).tobytes(),
        np.asarray(actions, dtype=action_dtype).tobytes(),
        np.asarray(rewards, dtype=np.float32).tobytes(),
        bool(terminated),
        bool(truncated),
    )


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


def _cartpole() -> VecEnv:
    return make_vec_env("CartPole-v1", n_envs=2, seed=0, wrapper_class=StepLog)


def _pendulum() -> VecEnv:
    return make_vec_env("Pendulum-v1", n_envs=2, seed=0, wrapper_class=StepLog, env_kwargs=dict(max_episode_steps=50))


def _grid_world() -> VecEnv:
    return make_vec_env("GridWorld-v0", n_envs=2, seed=0, wrapper_class=StepLog)


def _shifted_chain() -> VecEnv:
    # actions Discrete(2, start=5): the table's indices are shifted for the env
    return make_vec_env(RewardedChainEnv, n_envs=2, seed=0, wrapper_class=StepLog, env_kwargs=dict(action_start=5))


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
    "sarsa": (SARSA, _grid_world, {}, 300, 50),
    "expected-sarsa": (ExpectedSARSA, _grid_world, {}, 300, 50),
}


@pytest.mark.parametrize("name", list(RECORDING_CASES))
def test_recorder_records_every_transition(name: str) -> None:
    algo, make_env, hyperparameters, n_timesteps, flush_every = RECORDING_CASES[name]
    # (a copy: SB3 writes into policy_kwargs)
    policy = "TabularPolicy" if algo in TABULAR else "MlpPolicy"
    model = algo(policy, make_env(), seed=0, **copy.deepcopy(hyperparameters))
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
