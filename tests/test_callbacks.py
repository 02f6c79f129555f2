"""SB3 callbacks with REINFORCE, adapted from SB3's tests/test_callbacks.py."""

import os

import gymnasium as gym
import numpy as np
import pytest
from helpers import StopAfter
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnNoModelImprovement,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

from sb3_course import REINFORCE

ENV_ID = "CartPole-v1"


def make_model(n_envs: int = 1, **kwargs) -> REINFORCE:
    return REINFORCE(
        "MlpPolicy",
        make_vec_env(ENV_ID, n_envs=n_envs, seed=0),
        **{"n_episodes": 2, "policy_kwargs": dict(net_arch=[16]), "device": "cpu", "seed": 0, **kwargs},
    )


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("stop_at", [1, 7, 60])
def test_callback_stops_training_at_once(n_envs, stop_at):
    model = make_model(n_envs)
    callback = StopAfter(stop_at)
    model.learn(10_000, callback=callback)
    assert callback.n_calls == stop_at
    assert callback.calls_after_stop == 0
    assert model.num_timesteps == n_envs * stop_at
    # the updates before the stop happened, the interrupted rollout was not trained on
    assert model._n_updates < stop_at


class HookCounter(BaseCallback):
    """Count the hooks; check the buffer at the start and the end of each rollout."""

    def __init__(self, n_episodes: int):
        super().__init__()
        self.n_episodes = n_episodes
        self.counts = dict(training_start=0, rollout_start=0, step=0, rollout_end=0, training_end=0)
        self.updates_at_rollout_start: list[int] = []

    def _on_training_start(self) -> None:
        self.counts["training_start"] += 1

    def _on_rollout_start(self) -> None:
        self.counts["rollout_start"] += 1
        assert self.model.rollout_buffer.n_finished == 0
        self.updates_at_rollout_start.append(self.model._n_updates)

    def _on_step(self) -> bool:
        self.counts["step"] += 1
        return True

    def _on_rollout_end(self) -> None:
        self.counts["rollout_end"] += 1
        assert self.model.rollout_buffer.n_finished >= self.n_episodes
        # the rollout's locals are passed on
        assert "new_obs" in self.locals and "dones" in self.locals

    def _on_training_end(self) -> None:
        self.counts["training_end"] += 1


@pytest.mark.parametrize("n_envs", [1, 3])
def test_rollout_hooks_once_per_update(n_envs):
    model = make_model(n_envs, n_episodes=3)
    callback = HookCounter(n_episodes=3)
    model.learn(200, callback=callback)
    counts = callback.counts
    assert counts["training_start"] == counts["training_end"] == 1
    assert counts["rollout_start"] == counts["rollout_end"] == model._n_updates >= 2
    assert callback.updates_at_rollout_start == list(range(model._n_updates))
    assert counts["step"] * n_envs == model.num_timesteps


def test_callbacks(tmp_path):
    """SB3's test_callbacks: a CallbackList of the usual callbacks runs with REINFORCE."""
    log_folder = tmp_path / "logs"
    eval_env = make_vec_env(ENV_ID, n_envs=1, seed=1)
    checkpoint_callback = CheckpointCallback(save_freq=100, save_path=str(log_folder / "checkpoints"), name_prefix="rl_model")
    callback_on_best = StopTrainingOnRewardThreshold(reward_threshold=1e6, verbose=1)
    callback_after_eval = StopTrainingOnNoModelImprovement(max_no_improvement_evals=1000, verbose=1)
    eval_callback = EvalCallback(
        eval_env,
        callback_on_new_best=callback_on_best,
        callback_after_eval=callback_after_eval,
        best_model_save_path=str(log_folder),
        log_path=str(log_folder),
        eval_freq=100,
        n_eval_episodes=2,
        warn=False,
    )

    class EventCounter(BaseCallback):
        def _on_step(self) -> bool:
            return True

    event = EventCounter()
    every_n = EveryNTimesteps(n_steps=50, callback=event)
    callback = CallbackList([checkpoint_callback, eval_callback, every_n])

    model = make_model()
    model.learn(300, callback=callback)
    total = model.num_timesteps
    assert total >= 300

    checkpoints = sorted(os.listdir(log_folder / "checkpoints"))
    assert checkpoints == sorted(f"rl_model_{steps}_steps.zip" for steps in range(100, total + 1, 100))
    loaded = REINFORCE.load(log_folder / "checkpoints" / "rl_model_200_steps.zip", device="cpu")
    assert loaded.num_timesteps == 200

    assert eval_callback.n_calls == total
    evaluations = np.load(log_folder / "evaluations.npz")
    assert list(evaluations["timesteps"]) == list(range(100, total + 1, 100))
    assert evaluations["results"].shape == (total // 100, 2)
    assert (log_folder / "best_model.zip").exists()
    assert np.isfinite(eval_callback.best_mean_reward)
    assert event.n_calls == total // 50


@pytest.mark.parametrize("n_envs", [1, 2])
def test_stop_on_reward_threshold(n_envs):
    """Every CartPole episode scores >= 8: the first evaluation reaches the threshold and stops the training."""
    eval_env = make_vec_env(ENV_ID, n_envs=1, seed=1)
    stop = StopTrainingOnRewardThreshold(reward_threshold=1.0, verbose=0)
    eval_callback = EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=25, n_eval_episodes=2, warn=False)
    model = make_model(n_envs)
    model.learn(10_000, callback=eval_callback)
    assert model.num_timesteps == 25 * n_envs
    assert eval_callback.best_mean_reward >= 1.0
    assert stop.n_calls == 1


def test_stop_on_max_episodes():
    model = make_model()
    callback = StopTrainingOnMaxEpisodes(max_episodes=5)
    model.learn(10_000, callback=callback)
    assert callback.n_episodes == 5
    monitor = model.get_env().envs[0]
    assert isinstance(monitor, Monitor)
    lengths = monitor.get_episode_lengths()
    assert len(lengths) == 5
    assert model.num_timesteps == sum(lengths)
    assert model._n_updates == 2  # episodes 1-2 and 3-4; the fifth ends the training before its update


def test_stop_on_max_episodes_vec_env():
    model = make_model(n_envs=2)
    callback = StopTrainingOnMaxEpisodes(max_episodes=3)
    model.learn(10_000, callback=callback)
    assert callback.n_episodes >= 6  # max_episodes per env
    assert model.num_timesteps < 10_000


def test_eval_callback_with_gym_env(tmp_path):
    """EvalCallback wraps a plain gym env; its evaluations use predict with REINFORCE's policy."""
    eval_env = Monitor(gym.make(ENV_ID))
    eval_callback = EvalCallback(eval_env, eval_freq=30, n_eval_episodes=2, deterministic=True, log_path=str(tmp_path))
    model = make_model()
    model.learn(60, callback=eval_callback)
    assert len(eval_callback.evaluations_results) == model.num_timesteps // 30
    assert all(len(results) == 2 and min(results) >= 8 for results in eval_callback.evaluations_results)
    assert eval_callback.last_mean_reward > 0


@pytest.mark.filterwarnings("ignore:rich is experimental")
def test_progress_bar():
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    model = make_model()
    model.learn(50, progress_bar=True)
    assert model.num_timesteps >= 50
