"""
SB3's callbacks with our five algorithms, adapted from SB3's tests/test_callbacks.py: stopping at once, the hooks,
the usual callbacks in a CallbackList, the evaluation and stopping callbacks, the progress bar. The course's own
callbacks: test_callbacks_evaluation.py, test_callbacks_q_bias.py and test_callbacks_dataset_recorder.py.
"""

import os
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from helpers.algos import DEFAULT_ENV, MODEL_LIST, TABULAR, make_model
from helpers.callbacks import Recorder, StopAfter
from stable_baselines3.common.base_class import BaseAlgorithm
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

from sb3_course import FQI, REINFORCE


def callback_model(algo: type[BaseAlgorithm], n_envs: int = 1, **kwargs: Any) -> Any:
    """``algo`` on ``n_envs`` copies of its default env (CartPole, FrozenLake for the tabular methods), seeded."""
    if algo is FQI:
        # rounds of 50 transitions
        kwargs = dict(train_freq=50, **kwargs)
    return make_model(algo, make_vec_env(DEFAULT_ENV[algo], n_envs=n_envs, seed=0), **kwargs)


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("n_envs", [1, 2, 3])
@pytest.mark.parametrize("stop_at", [1, 7, 37, 60])
def test_callback_stops_training_at_once(algo, n_envs, stop_at):
    model = callback_model(algo, n_envs)
    callback = StopAfter(stop_at)
    model.learn(10_000, callback=callback)
    assert callback.n_calls == stop_at
    assert callback.calls_after_stop == 0
    assert model.num_timesteps == n_envs * stop_at
    if algo is REINFORCE:
        # the updates before the stop happened, the interrupted rollout was not trained on
        assert model._n_updates < stop_at
    elif algo is FQI:
        # rounds of 50 transitions: the interrupted round is not trained on
        assert model._n_iterations == 2 * (n_envs * stop_at // 50)
    else:
        # the tabular methods update at every step, before the callbacks
        assert model._n_updates == stop_at


class HookCounter(BaseCallback):
    """Count the hooks; REINFORCE: check the buffer at the start and the end of each rollout."""

    model: Any

    def __init__(self, n_episodes: int):
        super().__init__()
        self.n_episodes = n_episodes
        self.counts = dict(training_start=0, rollout_start=0, step=0, rollout_end=0, training_end=0)
        self.updates_at_rollout_start: list[int] = []

    def _on_training_start(self) -> None:
        self.counts["training_start"] += 1

    def _on_rollout_start(self) -> None:
        self.counts["rollout_start"] += 1
        if isinstance(self.model, REINFORCE):
            assert self.model.rollout_buffer.n_finished == 0
        self.updates_at_rollout_start.append(self.model._n_updates)

    def _on_step(self) -> bool:
        self.counts["step"] += 1
        return True

    def _on_rollout_end(self) -> None:
        self.counts["rollout_end"] += 1
        if isinstance(self.model, REINFORCE):
            assert self.model.rollout_buffer.n_finished >= self.n_episodes
            # the rollout's locals are passed on
            assert "new_obs" in self.locals and "dones" in self.locals

    def _on_training_end(self) -> None:
        self.counts["training_end"] += 1


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("n_envs", [1, 3])
def test_rollout_hooks(algo, n_envs):
    """REINFORCE: one rollout per update; FQI: one per collection round; the tabular methods: one per learn()."""
    model = callback_model(algo, n_envs, **(dict(n_episodes=3) if algo is REINFORCE else {}))
    callback = HookCounter(n_episodes=3)
    model.learn(200, callback=callback)
    counts = callback.counts
    assert counts["training_start"] == counts["training_end"] == 1
    assert counts["step"] * n_envs == model.num_timesteps
    if algo is REINFORCE:
        assert counts["rollout_start"] == counts["rollout_end"] == model._n_updates >= 2
        assert callback.updates_at_rollout_start == list(range(model._n_updates))
    elif algo is FQI:
        # rounds of ceil(50 / n_envs) steps
        assert counts["rollout_start"] == counts["rollout_end"] == -(-200 // (n_envs * -(-50 // n_envs)))
    else:
        assert counts["rollout_start"] == counts["rollout_end"] == 1


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_callbacks(tmp_path, algo):
    """SB3's test_callbacks: a CallbackList of the usual callbacks runs with each algorithm."""
    log_folder = tmp_path / "logs"
    eval_env = make_vec_env(DEFAULT_ENV[algo], n_envs=1, seed=1)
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

    model = make_model(algo, make_vec_env(DEFAULT_ENV[algo], n_envs=1, seed=0))
    model.learn(300, callback=callback)
    total = model.num_timesteps
    assert total >= 300

    checkpoints = sorted(os.listdir(log_folder / "checkpoints"))
    assert checkpoints == sorted(f"rl_model_{steps}_steps.zip" for steps in range(100, total + 1, 100))
    # (FQI: the buffer of enjoy, FQI.load(..., buffer_size=1))
    extra = dict(buffer_size=1) if algo is FQI else {}
    for steps in range(100, total + 1, 100):
        loaded = algo.load(log_folder / "checkpoints" / f"rl_model_{steps}_steps.zip", device="cpu", **extra)
        assert loaded.num_timesteps == steps

    assert eval_callback.n_calls == total
    evaluations = np.load(log_folder / "evaluations.npz")
    assert list(evaluations["timesteps"]) == list(range(100, total + 1, 100))
    assert evaluations["results"].shape == (total // 100, 2)
    assert (log_folder / "best_model.zip").exists()
    assert np.isfinite(eval_callback.best_mean_reward)
    assert event.n_calls == total // 50


# the env every episode of which scores at least the threshold (CartPole: 8 steps; FrozenLake: 0 or 1)
REWARD_FLOOR = {algo: 0.0 if algo in TABULAR else 8.0 for algo in MODEL_LIST}


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("n_envs", [1, 2])
def test_stop_on_reward_threshold(algo, n_envs):
    """Every episode scores at least the threshold: the first evaluation reaches it and stops the training."""
    threshold = min(REWARD_FLOOR[algo], 1.0)
    eval_env = make_vec_env(DEFAULT_ENV[algo], n_envs=1, seed=1)
    stop = StopTrainingOnRewardThreshold(reward_threshold=threshold, verbose=0)
    eval_callback = EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=25, n_eval_episodes=2, warn=False)
    model = callback_model(algo, n_envs)
    model.learn(10_000, callback=eval_callback)
    assert model.num_timesteps == 25 * n_envs
    assert eval_callback.best_mean_reward >= threshold
    assert stop.n_calls == 1


# episodes to stop after
MAX_EPISODES: dict[type[BaseAlgorithm], int] = {REINFORCE: 5, FQI: 2, **{algo: 5 for algo in TABULAR}}


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_stop_on_max_episodes(algo):
    model = callback_model(algo)
    callback = StopTrainingOnMaxEpisodes(max_episodes=MAX_EPISODES[algo])
    model.learn(10_000, callback=callback)
    assert callback.n_episodes == MAX_EPISODES[algo]
    monitor = model.get_env().envs[0]
    assert isinstance(monitor, Monitor)
    lengths = monitor.get_episode_lengths()
    assert len(lengths) == MAX_EPISODES[algo]
    # it stopped at the step that ended the last episode
    assert model.num_timesteps == sum(lengths)
    if algo is REINFORCE:
        assert model._n_updates == 2  # episodes 1-2 and 3-4; the fifth ends the training before its update
    elif algo is FQI:
        # about 20 steps of random CartPole; SB3 stops before it records the episode the callback stopped at
        (first_episode,) = model.ep_info_buffer
        assert first_episode["l"] < model.num_timesteps < 100


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_stop_on_max_episodes_vec_env(algo):
    model = callback_model(algo, n_envs=2)
    callback = StopTrainingOnMaxEpisodes(max_episodes=3)
    model.learn(10_000, callback=callback)
    assert callback.n_episodes >= 6  # max_episodes per env
    assert model.num_timesteps < 10_000


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_eval_callback_with_gym_env(tmp_path, algo):
    """EvalCallback wraps a plain gym env; its evaluations use the algorithm's predict."""
    eval_env = Monitor(gym.make(DEFAULT_ENV[algo]))
    eval_callback = EvalCallback(eval_env, eval_freq=30, n_eval_episodes=2, deterministic=True, log_path=str(tmp_path))
    model = callback_model(algo)
    model.learn(60, callback=eval_callback)
    assert len(eval_callback.evaluations_results) == model.num_timesteps // 30
    floor = REWARD_FLOOR[algo]
    assert all(len(results) == 2 and min(results) >= floor for results in eval_callback.evaluations_results)
    assert eval_callback.last_mean_reward >= floor
    if algo not in TABULAR:
        assert eval_callback.last_mean_reward > 0


@pytest.mark.filterwarnings("ignore:rich is experimental")
@pytest.mark.parametrize("algo", MODEL_LIST)
def test_progress_bar(algo):
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    model = callback_model(algo)
    model.learn(50, progress_bar=True)
    assert model.num_timesteps >= 50


@pytest.mark.parametrize("algo", TABULAR)
def test_tabular_learns_until_eval_callback_stops_it(tmp_path, algo):
    """GridWorld's optimum is -2 on average: EvalCallback (10 greedy episodes) stops the training at -2.5."""
    model = make_model(algo, make_vec_env("GridWorld-v0", n_envs=4, seed=0), learning_rate=0.5, gamma=1.0)
    eval_env = make_vec_env("GridWorld-v0", n_envs=1, seed=5)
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
