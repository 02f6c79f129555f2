"""Seeded runs of our five algorithms are reproducible, adapted from SB3's tests/test_deterministic.py."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TABULAR, Recorder, make_model
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI, REINFORCE

ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    # (SB3's IdentityEnvBox draws its states from an unseeded space when n_envs > 1: not usable here)
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=10),
}
# (algorithm, env kind, options, seed, timesteps)
CASES: list[tuple[type[BaseAlgorithm], str, dict[str, Any], int, int]] = [
    *[
        (
            REINFORCE,
            kind,
            # shuffled minibatches: the critic's randperm must be seeded too
            dict(baseline=baseline, value_batch_size=8, n_value_epochs=2),
            3,
            150,
        )
        for kind in ENVS
        for baseline in ("none", "mean", "value")
    ],
    *[(FQI, kind, dict(double_q=True, exploration_fraction=0.5, train_freq=50), 3, 150) for kind in ENVS],
    *[(algo, "FrozenLake-v1", {}, 0, 2000) for algo in TABULAR],
]


def case_id(case: tuple[type[BaseAlgorithm], str, dict[str, Any], int, int]) -> str:
    algo, kind, options = case[:3]
    return "-".join([algo.__name__, kind, *([options["baseline"]] if "baseline" in options else [])])


def run(algo: type[BaseAlgorithm], kind: str, options: dict[str, Any], n_envs: int, seed: int, n_steps: int):
    # (the tabular runs on a toy-text env id)
    env = make_vec_env(kind, n_envs=n_envs, seed=0) if algo in TABULAR else make_vec_env(ENVS[kind], n_envs=n_envs)
    model = make_model(algo, env, seed=seed, **options)
    recorder = Recorder("actions", "rewards")
    model.learn(n_steps, callback=recorder)
    obs = env.reset()
    predictions = [model.predict(obs, deterministic=deterministic)[0] for deterministic in (True, False)]
    params = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    return model, recorder, params, predictions


@pytest.mark.parametrize("algo, kind, options, seed, n_steps", CASES, ids=[case_id(case) for case in CASES])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_deterministic_training(algo, kind, options, seed, n_steps, n_envs):
    model_1, recorder_1, params_1, predictions_1 = run(algo, kind, options, n_envs, seed, n_steps)
    model_2, recorder_2, params_2, predictions_2 = run(algo, kind, options, n_envs, seed, n_steps)

    assert model_1._n_updates > 0
    assert model_1.num_timesteps == model_2.num_timesteps
    assert len(recorder_1.records) == len(recorder_2.records) == model_1.num_timesteps // n_envs
    for record_1, record_2 in zip(recorder_1.records, recorder_2.records, strict=True):
        np.testing.assert_array_equal(record_1["actions"], record_2["actions"])
        np.testing.assert_array_equal(record_1["rewards"], record_2["rewards"])
    assert set(params_1) == set(params_2)
    for name in params_1:
        assert th.equal(params_1[name], params_2[name]), name
    for prediction_1, prediction_2 in zip(predictions_1, predictions_2, strict=True):
        np.testing.assert_array_equal(prediction_1, prediction_2)
    if algo is REINFORCE:
        assert model_1._n_updates >= 2
        assert model_1.mean_baseline == model_2.mean_baseline
        assert model_1.logger.name_to_value["train/policy_loss"] == model_2.logger.name_to_value["train/policy_loss"]
    elif algo is FQI:
        assert len(recorder_1.records) == 150 // n_envs
    else:
        np.testing.assert_array_equal(model_1.q_values(np.arange(16)), model_2.q_values(np.arange(16)))


# REINFORCE with its critic, FQI, the tabular methods
DIFFERENT_SEED_CASES = [case for case in CASES if case[0] is not REINFORCE or case[2]["baseline"] == "value"]


@pytest.mark.parametrize(
    "algo, kind, options, seed, n_steps", DIFFERENT_SEED_CASES, ids=[case_id(case) for case in DIFFERENT_SEED_CASES]
)
def test_different_seeds_differ(algo, kind, options, seed, n_steps):
    """The check above can fail: another seed gives another run."""
    _, recorder_1, params_1, _ = run(algo, kind, options, 1, seed, n_steps)
    _, recorder_2, params_2, _ = run(algo, kind, options, 1, seed + 1, n_steps)
    n = min(len(recorder_1.records), len(recorder_2.records))
    actions_1 = np.concatenate([record["actions"] for record in recorder_1.records[:n]])
    actions_2 = np.concatenate([record["actions"] for record in recorder_2.records[:n]])
    assert not np.array_equal(actions_1, actions_2)
    assert any(not th.equal(params_1[name], params_2[name]) for name in params_1)
