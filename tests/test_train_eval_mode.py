"""
Train / eval mode of our algorithms' networks (dropout, batch norm), adapted from SB3's tests/test_train_eval_mode.py:
predict runs in eval mode for all five; REINFORCE's rollouts, critic and policy gradient, FQI's target pass and
regression, the tabular steps each run in the mode of their role.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers.algos import TABULAR, make_model
from helpers.callbacks import PredictEveryStep, Recorder
from helpers.datasets import ROWS, hand_made_batch_norm_fqi
from helpers.networks import FlattenBatchNormDropoutExtractor

from sb3_course import FQI, REINFORCE

ENVS = {
    "CartPole-v1": lambda: gym.make("CartPole-v1"),
    "Pendulum-v1": lambda: gym.make("Pendulum-v1", max_episode_steps=20),
}


def reinforce_model(env_id: str, baseline: str = "none", **kwargs: Any) -> REINFORCE:
    policy_kwargs = dict(net_arch=[16, 16], features_extractor_class=FlattenBatchNormDropoutExtractor)
    params: dict[str, Any] = dict(n_episodes=2, baseline=baseline, policy_kwargs=policy_kwargs, device="cpu", seed=1)
    params.update(kwargs)
    return REINFORCE("MlpPolicy", ENVS[env_id](), **params)


def extractors(model: Any) -> list[FlattenBatchNormDropoutExtractor]:
    """The batch-norm extractors of a model: REINFORCE's actor and critic, FQI's Q-network, none for a table."""
    if isinstance(model, REINFORCE):
        modules = [model.policy.features_extractor]
        if model.baseline == "value":
            modules.append(model.policy.vf_features_extractor)
        return modules  # type: ignore[return-value]
    if isinstance(model, FQI):
        return [model.policy.q_net.features_extractor]  # type: ignore[list-item]
    return []


def batch_norm_stats(model: Any) -> list[th.Tensor]:
    stats = []
    for extractor in extractors(model):
        running_mean = extractor.batch_norm.running_mean
        assert running_mean is not None
        stats += [extractor.batch_norm.bias.detach().clone(), running_mean.clone()]
    return stats


# ---- predict: eval mode, for all five -------------------------------------------------------------------------------


def predicting_model(case: tuple[Any, str]) -> tuple[Any, np.ndarray]:
    """A model of the case and one observation to predict from."""
    algo, name = case
    model: Any
    if algo is REINFORCE:
        env_id, baseline = name.rsplit("-", 1)
        model = reinforce_model(env_id, baseline)
        return model, model.get_env().reset()
    if algo is FQI:
        model = hand_made_batch_norm_fqi(name, gradient_steps=3, target_batch_size=64 * 3)
        model.learn(6)
        return model, np.array([[0.3, -0.2]], dtype=np.float32)
    model = make_model(algo)
    model.learn(100)
    return model, np.array([3])


PREDICT_CASES = [
    *[(REINFORCE, f"{env_id}-{baseline}") for env_id in ENVS for baseline in ("none", "value")],
    *[(FQI, kind) for kind in ("discrete", "box")],
    *[(algo, "FrozenLake-v1") for algo in TABULAR],
]


@pytest.mark.parametrize("case", PREDICT_CASES, ids=lambda case: f"{case[0].__name__}-{case[1]}")
def test_predict_with_dropout_batch_norm(case):
    """predict runs in eval mode, without gradients: the same output every time, batch norm statistics kept."""
    model, observation = predicting_model(case)
    model.policy.set_training_mode(True)
    before = batch_norm_stats(model)
    for extractor in extractors(model):
        extractor.calls.clear()
    batch = np.repeat(observation, 8, axis=0)
    # (FQI's greedy Box action is CEM's random search: not the same twice)
    if not (isinstance(model, FQI) and isinstance(model.action_space, gym.spaces.Box)):
        first_prediction, _ = model.predict(observation, deterministic=True)
        for _ in range(5):
            prediction, _ = model.predict(observation, deterministic=True)
            np.testing.assert_allclose(first_prediction, prediction)
        # a batch of identical observations: no dropout noise between them
        predictions, _ = model.predict(batch, deterministic=True)
        np.testing.assert_allclose(predictions, np.repeat(first_prediction, 8, axis=0))
        if isinstance(model, FQI):
            q_values = model.q_values(batch)
            np.testing.assert_allclose(q_values, np.repeat(q_values[:1], 8, axis=0), rtol=1e-6)
    else:
        model.predict(batch, deterministic=True)
    for stat_before, stat_after in zip(before, batch_norm_stats(model), strict=True):
        assert th.isclose(stat_before, stat_after).all()
    # (the acting network's: REINFORCE's critic does not act)
    for extractor in extractors(model)[:1]:
        assert extractor.calls and not any(training or grad for training, grad, _ in extractor.calls)
    # as in SB3, predict leaves the policy in eval mode
    assert not model.policy.training
    assert not any(module.training for module in model.policy.modules())


# ---- REINFORCE: rollouts and the critic's values in eval mode, the updates in train mode ----------------------------


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_reinforce_train_with_batch_norm(env_id, baseline):
    model = reinforce_model(env_id, baseline)
    before = batch_norm_stats(model)
    model.learn(total_timesteps=120)
    after = batch_norm_stats(model)
    assert len(before) == (4 if baseline == "value" else 2)
    for stat_before, stat_after in zip(before, after, strict=True):
        assert (~th.isclose(stat_before, stat_after)).all()


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("baseline", ["none", "value"])
def test_reinforce_collect_rollouts_with_batch_norm(env_id, baseline):
    """Rollouts run the policy in eval mode: batch norm statistics do not move, dropout is off."""
    model = reinforce_model(env_id, baseline)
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


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_reinforce_train_in_training_mode(baseline):
    """train() computes log pi(a|s) in training mode (with gradients), even after predict put the policy in eval mode."""
    model = reinforce_model("CartPole-v1", baseline)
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


def critic_calls_of_one_update(model: Any) -> Any:
    """:return: the critic's features extractor, holding the calls of one rollout's update (train()) only"""
    _, callback = model._setup_learn(total_timesteps=200)
    assert model.collect_rollouts(model.get_env(), callback, model.rollout_buffer, n_rollout_steps=1)
    critic = model.policy.vf_features_extractor
    critic.calls.clear()
    model.train()
    return critic


def test_reinforce_critic_fit_in_training_mode():
    critic = critic_calls_of_one_update(reinforce_model("CartPole-v1", "value", n_value_epochs=3))
    fit_calls = [call for call in critic.calls if call[1]]
    assert len(fit_calls) == 3
    assert all(training for training, _, _ in fit_calls)


def test_reinforce_value_baseline_computed_in_eval_mode():
    """
    The baseline V(s_t) and the bootstrap V(s_T) are evaluations of the critic, not training steps: they must not
    see dropout noise or batch statistics (SB3's PPO/A2C compute their values in eval mode, during the rollout).
    """
    critic = critic_calls_of_one_update(reinforce_model("Pendulum-v1", "value", n_episodes=2))
    evaluation_calls = [call for call in critic.calls if not call[1]]
    # V(s_t) of the 40 steps and V(s_T) of the 2 truncated episodes
    assert sorted(size for _, _, size in evaluation_calls) == [2, 40]
    assert not any(training for training, _, _ in evaluation_calls), "the value baseline was computed in training mode"


def test_reinforce_value_baseline_with_batch_norm_and_one_truncated_episode():
    """One truncated episode per update: V(s_T) of a single observation must not go through batch norm in training mode."""
    model = reinforce_model("Pendulum-v1", "value", n_episodes=1)
    model.learn(total_timesteps=40)
    assert model._n_updates == 2


# ---- FQI: the target pass in eval mode, the regression in train mode ------------------------------------------------


@pytest.mark.parametrize("kind", ["discrete", "box"])
@pytest.mark.parametrize("double_q", [False, True])
def test_fqi_targets_and_regression_modes(kind, double_q):
    """Targets (and predict) in eval mode without gradients; the regression in train mode with gradients."""
    model = hand_made_batch_norm_fqi(kind, gradient_steps=3, double_q=double_q, target_batch_size=64 * 3)
    extractor = model.policy.q_net.features_extractor
    target_extractor = model.policy.q_net_target.features_extractor
    assert extractor is not target_extractor
    model.learn(6)
    # minibatches of batch_size=4 for the regression, the 6 next observations at once for the targets
    regression = [call for call in extractor.calls if call[2] == 4]
    evaluation = [call for call in extractor.calls if call[2] == len(ROWS)]
    assert len(regression) + len(evaluation) == len(extractor.calls)
    assert len(regression) == 6 and all(training for training, _, _ in regression)
    assert len(evaluation) == 2 and not any(training or grad for training, grad, _ in evaluation)
    target_calls = target_extractor.calls
    assert bool(target_calls) == double_q
    assert not any(training or grad for training, grad, _ in target_calls)
    # predict: eval mode, identical outputs for identical inputs (no dropout), batch norm statistics kept
    extractor.calls.clear()
    running_mean = extractor.batch_norm.running_mean.clone()
    model.policy.set_training_mode(True)
    obs = np.repeat(np.array([[0.3, -0.2]], dtype=np.float32), 8, axis=0)
    if kind == "discrete":
        actions, _ = model.predict(obs, deterministic=True)
        assert (actions == actions[0]).all()
        q_values = model.q_values(obs)
        np.testing.assert_allclose(q_values, np.repeat(q_values[:1], 8, axis=0), rtol=1e-6)
    else:
        model.predict(obs, deterministic=True)
    assert extractor.calls and not any(training or grad for training, grad, _ in extractor.calls)
    assert th.equal(running_mean, extractor.batch_norm.running_mean)


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqi_regression_trains_the_features_extractor(kind):
    """
    The regression's loss reaches the features extractor (with gradients) and trains it, for Box actions too:
    CEMQPolicy builds its critic with share_features_extractor=False so that "the critic's loss trains its features
    extractor" (the CnnPolicy's DQN2013CNN for image observations).
    """
    model = hand_made_batch_norm_fqi(kind, gradient_steps=3, learning_rate=0.1)
    extractor = model.policy.q_net.features_extractor
    weight = extractor.batch_norm.weight.detach().clone()
    model.learn(3)
    regression = [call for call in extractor.calls if call[0]]
    assert len(regression) == 3
    assert all(grad for _, grad, _ in regression), "the regression ran the features extractor without gradients"
    assert not th.equal(weight, extractor.batch_norm.weight), "the features extractor was not trained"


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqi_batch_norm_statistics_move_in_regression_only(kind):
    model = hand_made_batch_norm_fqi(kind, gradient_steps=3)
    extractor = model.policy.q_net.features_extractor
    before = extractor.batch_norm.running_mean.clone()
    model.compute_targets(model.transitions())
    assert th.equal(before, extractor.batch_norm.running_mean)
    model.learn(3)
    assert not th.allclose(before, extractor.batch_norm.running_mean)


# ---- the tabular methods: each step trains in train mode ------------------------------------------------------------


@pytest.mark.parametrize("algo", TABULAR)
def test_tabular_steps_in_train_mode_after_predict(algo):
    """A callback's predict (eval mode, as EvalCallback's) does not leave the next steps in eval mode."""
    model = make_model(algo)
    # (the recorder first: it sees the mode each step trains in, before the predict of that step)
    recorder = Recorder("actions")
    model.learn(300, callback=[recorder, PredictEveryStep()])
    assert len(recorder.modes) == 300 and all(recorder.modes)
    assert model.policy.training
    model.predict(np.arange(16), deterministic=True)
    assert not model.policy.training
