"""Seeded runs are reproducible, adapted from SB3's tests/test_deterministic.py."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import REINFORCE

SEED = 3
ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    # (SB3's IdentityEnvBox draws its states from an unseeded space when n_envs > 1: not usable here)
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=10),
}


class RecordCallback(BaseCallback):
    def __init__(self):
        super().__init__()
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []

    def _on_step(self) -> bool:
        self.actions.append(np.copy(self.locals["actions"]))
        self.rewards.append(np.copy(self.locals["rewards"]))
        return True


def run(kind: str, n_envs: int, baseline: str, seed: int = SEED):
    env = make_vec_env(ENVS[kind], n_envs=n_envs)
    model = REINFORCE(
        "MlpPolicy",
        env,
        n_episodes=2,
        baseline=baseline,
        value_batch_size=8,  # shuffled minibatches: the critic's randperm must be seeded too
        n_value_epochs=2,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=seed,
    )
    callback = RecordCallback()
    model.learn(150, callback=callback)
    obs = env.reset()
    predictions = [model.predict(obs, deterministic=deterministic)[0] for deterministic in (True, False)]
    params = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    return model, callback, params, predictions


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_deterministic_training(kind, n_envs, baseline):
    model_1, callback_1, params_1, predictions_1 = run(kind, n_envs, baseline)
    model_2, callback_2, params_2, predictions_2 = run(kind, n_envs, baseline)

    assert model_1._n_updates >= 2
    assert model_1.num_timesteps == model_2.num_timesteps
    assert len(callback_1.actions) == len(callback_2.actions) == model_1.num_timesteps // n_envs
    for actions_1, actions_2 in zip(callback_1.actions, callback_2.actions, strict=True):
        np.testing.assert_array_equal(actions_1, actions_2)
    for rewards_1, rewards_2 in zip(callback_1.rewards, callback_2.rewards, strict=True):
        np.testing.assert_array_equal(rewards_1, rewards_2)
    assert set(params_1) == set(params_2)
    for name in params_1:
        assert th.equal(params_1[name], params_2[name]), name
    for prediction_1, prediction_2 in zip(predictions_1, predictions_2, strict=True):
        np.testing.assert_array_equal(prediction_1, prediction_2)
    assert model_1.mean_baseline == model_2.mean_baseline
    assert model_1.logger.name_to_value["train/policy_loss"] == model_2.logger.name_to_value["train/policy_loss"]


@pytest.mark.parametrize("kind", list(ENVS))
def test_different_seeds_differ(kind):
    """The check above can fail: another seed gives another run."""
    _, callback_1, params_1, _ = run(kind, 1, "value", seed=SEED)
    _, callback_2, params_2, _ = run(kind, 1, "value", seed=SEED + 1)
    n = min(len(callback_1.actions), len(callback_2.actions))
    actions_1 = np.concatenate(callback_1.actions[:n])
    actions_2 = np.concatenate(callback_2.actions[:n])
    assert not np.array_equal(actions_1, actions_2)
    assert any(not th.equal(params_1[name], params_2[name]) for name in params_1)
