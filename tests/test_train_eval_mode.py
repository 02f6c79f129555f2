"""Train / eval mode of REINFORCE's networks (dropout, batch norm), adapted from SB3's tests/test_train_eval_mode.py."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import FlattenBatchNormDropoutExtractor
from stable_baselines3.common.callbacks import BaseCallback

from sb3_course import REINFORCE

ENVS = {
    "CartPole-v1": lambda: gym.make("CartPole-v1"),
    "Pendulum-v1": lambda: gym.make("Pendulum-v1", max_episode_steps=20),
}


def make_model(env_id: str, baseline: str = "none", **kwargs) -> REINFORCE:
    policy_kwargs = dict(net_arch=[16, 16], features_extractor_class=FlattenBatchNormDropoutExtractor)
    params = dict(n_episodes=2, baseline=baseline, policy_kwargs=policy_kwargs, device="cpu", seed=1)
    params.update(kwargs)
    return REINFORCE("MlpPolicy", ENVS[env_id](), **params)


def extractors(model: REINFORCE) -> list[FlattenBatchNormDropoutExtractor]:
    modules = [model.policy.features_extractor]
    if model.baseline == "value":
        modules.append(model.policy.vf_features_extractor)
    return modules  # type: ignore[return-value]


def batch_norm_stats(model: REINFORCE) -> list[th.Tensor]:
    stats = []
    for extractor in extractors(model):
        stats += [extractor.batch_norm.bias.detach().clone(), extractor.batch_norm.running_mean.clone()]
    return stats


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_train_with_batch_norm(env_id, baseline):
    model = make_model(env_id, baseline)
    before = batch_norm_stats(model)
    model.learn(total_timesteps=120)
    after = batch_norm_stats(model)
    assert len(before) == (4 if baseline == "value" else 2)
    for stat_before, stat_after in zip(before, after, strict=True):
        assert (~th.isclose(stat_before, stat_after)).all()


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("baseline", ["none", "value"])
def test_collect_rollouts_with_batch_norm(env_id, baseline):
    """Rollouts run the policy in eval mode: batch norm statistics do not move, dropout is off."""
    model = make_model(env_id, baseline)
    model.policy.set_training_mode(True)
    before = batch_norm_stats(model)
    _, callback = model._setup_learn(total_timesteps=200)
    for _ in range(2):
        assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
        model.rollout_buffer.pop_finished()
    for stat_before, stat_after in zip(before, batch_norm_stats(model), strict=True):
        assert th.isclose(stat_before, stat_after).all()
    calls = model.policy.features_extractor.calls
    assert len(calls) == model.num_timesteps
    assert not any(training for training, _, _ in calls)
    assert not any(grad for _, grad, _ in calls)


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("baseline", ["none", "value"])
def test_predict_with_dropout_batch_norm(env_id, baseline):
    model = make_model(env_id, baseline)
    model.policy.set_training_mode(True)
    before = batch_norm_stats(model)
    env = model.get_env()
    observation = env.reset()
    first_prediction, _ = model.predict(observation, deterministic=True)
    for _ in range(5):
        prediction, _ = model.predict(observation, deterministic=True)
        np.testing.assert_allclose(first_prediction, prediction)
    # a batch of identical observations: no dropout noise between them
    batch = np.repeat(observation, 8, axis=0)
    predictions, _ = model.predict(batch, deterministic=True)
    np.testing.assert_allclose(predictions, np.repeat(first_prediction, 8, axis=0))
    for stat_before, stat_after in zip(before, batch_norm_stats(model), strict=True):
        assert th.isclose(stat_before, stat_after).all()
    calls = model.policy.features_extractor.calls
    assert calls and not any(training for training, _, _ in calls)
    # as in SB3, predict leaves the policy in eval mode
    assert not model.policy.training
    assert not any(module.training for module in model.policy.modules())


class PredictEveryStep(BaseCallback):
    """Calls predict in the middle of the rollouts (as EvalCallback does)."""

    def _on_step(self) -> bool:
        self.model.predict(self.locals["new_obs"], deterministic=True)
        return True


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_train_in_training_mode(baseline):
    """train() computes log pi(a|s) in training mode (with gradients), even after predict put the policy in eval mode."""
    model = make_model("CartPole-v1", baseline)
    _, callback = model._setup_learn(total_timesteps=200, callback=PredictEveryStep())
    assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
    assert not model.policy.training
    n_steps = sum(len(episode) for episode in model.rollout_buffer.finished)
    extractor = model.policy.features_extractor
    extractor.calls.clear()
    model.train()
    actor_calls = [call for call in extractor.calls if call[1]]
    assert actor_calls, "the policy gradient never ran the actor"
    assert all(training for training, _, _ in actor_calls)
    assert all(size == n_steps for _, _, size in actor_calls)
    assert model.policy.training
    # the next rollout is in eval mode again
    extractor.calls.clear()
    assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
    assert extractor.calls and not any(training for training, _, _ in extractor.calls)


def test_critic_fit_in_training_mode():
    model = make_model("CartPole-v1", "value", n_value_epochs=3)
    _, callback = model._setup_learn(total_timesteps=200)
    assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
    critic = model.policy.vf_features_extractor
    critic.calls.clear()
    model.train()
    fit_calls = [call for call in critic.calls if call[1]]
    assert len(fit_calls) == 3
    assert all(training for training, _, _ in fit_calls)


def test_value_baseline_computed_in_eval_mode():
    """
    The baseline V(s_t) and the bootstrap V(s_T) are evaluations of the critic, not training steps: they must not
    see dropout noise or batch statistics (SB3's PPO/A2C compute their values in eval mode, during the rollout).
    """
    model = make_model("Pendulum-v1", "value", n_episodes=2)
    _, callback = model._setup_learn(total_timesteps=200)
    assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
    critic = model.policy.vf_features_extractor
    critic.calls.clear()
    model.train()
    evaluation_calls = [call for call in critic.calls if not call[1]]
    # V(s_t) of the 40 steps and V(s_T) of the 2 truncated episodes
    assert sorted(size for _, _, size in evaluation_calls) == [2, 40]
    assert not any(training for training, _, _ in evaluation_calls), "the value baseline was computed in training mode"


def test_value_baseline_with_batch_norm_and_one_truncated_episode():
    """One truncated episode per update: V(s_T) of a single observation must not go through batch norm in training mode."""
    model = make_model("Pendulum-v1", "value", n_episodes=1)
    model.learn(total_timesteps=40)
    assert model._n_updates == 2
