"""
The evaluation env the course's evaluation callbacks build from the training env (``make_eval_env_like``) and
``SolvedCallback``, the first timestep at which the evaluation mean reaches a threshold.
"""

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.callbacks import read_progress
from helpers.envs import RewardedChainEnv, logged_env
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_atari_env, make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize, VecTransposeImage

from sb3_course import QLearning
from sb3_course.callbacks import QValueBiasCallback, SolvedCallback, make_eval_env_like
from sb3_course.wrappers import OneHotObservation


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
        "CartPole-v1",
        n_envs=2,
        seed=0,
        monitor_dir=str(tmp_path),
        # (SB3 types wrapper_class without the wrapper_kwargs it is called with)
        wrapper_class=ScaleReward,  # type: ignore[arg-type]
        wrapper_kwargs=dict(scale=3.0),
    )
    training.reset()
    state = training.envs[0].unwrapped.state.copy()  # type: ignore[attr-defined]
    eval_env = make_eval_env_like(training)
    env = eval_env.envs[0]  # type: ignore[attr-defined]
    assert isinstance(env, ScaleReward) and env.scale == 3.0
    assert env.unwrapped is not training.envs[0].unwrapped  # type: ignore[attr-defined]
    monitor = env.env
    assert isinstance(monitor, Monitor) and monitor.results_writer is None
    assert training.envs[0].env.results_writer is not None  # type: ignore[attr-defined]
    eval_env.reset()
    _, rewards, _, _ = eval_env.step(np.array([1]))
    assert rewards[0] == 3.0
    # the training env is untouched
    np.testing.assert_array_equal(training.envs[0].unwrapped.state, state)  # type: ignore[attr-defined]
    # an env without spec (a class, not an id) is copied too
    assert isinstance(make_eval_env_like(make_vec_env(RewardedChainEnv, n_envs=1)).envs[0].unwrapped, RewardedChainEnv)  # type: ignore[attr-defined]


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
    assert isinstance(mirrored.obs_rms, RunningMeanStd) and isinstance(normalize.obs_rms, RunningMeanStd)
    np.testing.assert_array_equal(mirrored.obs_rms.mean, normalize.obs_rms.mean)
    assert mirrored.obs_rms is not normalize.obs_rms
    assert eval_env.observation_space == training.observation_space


def test_eval_env_mirrors_transpose_image() -> None:
    training = VecTransposeImage(make_vec_env(TinyImageEnv, n_envs=2, seed=0))
    eval_env = make_eval_env_like(training)
    assert isinstance(eval_env, VecTransposeImage)
    assert eval_env.observation_space == training.observation_space
    obs = eval_env.reset()
    assert isinstance(obs, np.ndarray) and obs.shape == (1, 3, 8, 8)


def test_eval_env_like_atari_pipeline() -> None:
    pytest.importorskip("ale_py")
    training = VecTransposeImage(VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0), n_stack=4))
    eval_env = make_eval_env_like(training)
    # SB3's AtariWrapper records no arguments: the sub-env is copied, the vec wrappers mirrored
    assert type(eval_env.unwrapped.envs[0]).__name__ == "AtariWrapper"  # type: ignore[attr-defined]
    assert eval_env.observation_space == training.observation_space == spaces.Box(0, 255, (4, 84, 84), np.uint8)
    obs = eval_env.reset()
    assert isinstance(obs, np.ndarray) and obs.shape == (1, 4, 84, 84)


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
        QLearning("TabularPolicy", make_vec_env(RewardedChainEnv, n_envs=1)).learn(10, callback=SolvedCallback(eval_freq=5))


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
    with pytest.raises(ValueError, match="Invalid threshold='high': expected None or a finite number"):
        SolvedCallback(threshold="high")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Invalid eval_freq=0: expected an integer >= 1"):
        SolvedCallback(eval_freq=0)
