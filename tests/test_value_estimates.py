"""
The value-estimate protocol and its table (``sb3_course.common.value_estimates``): for every stock class of the table
the estimate equals the one computed by hand from its networks; a model that implements the protocol answers for
itself, action values first; a model with no estimate is refused with the message the callbacks show.
"""

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th
from sb3_contrib import QRDQN, TQC, RecurrentPPO
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

from sb3_course import FQI, REINFORCE, QLearning
from sb3_course.common.value_estimates import (
    ActionValueModel,
    StateValueModel,
    find_value_estimate,
    q_of_actions,
    value_estimate,
)

RNG = np.random.default_rng(0)
CARTPOLE_OBS = RNG.normal(size=(6, 4)).astype(np.float32)
PENDULUM_OBS = RNG.normal(size=(6, 3)).astype(np.float32)
# Pendulum's torques are in [-2, 2]: the critics see them scaled to [-1, 1]
TORQUES = RNG.uniform(-2.0, 2.0, size=(6, 1)).astype(np.float32)


def set_random_linear(layer: Any, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """:return: the weight and bias drawn into ``layer`` (a ``th.nn.Linear``), as float64 arrays"""
    rng = np.random.default_rng(seed)
    weight, bias = rng.normal(size=tuple(layer.weight.shape)), rng.normal(size=tuple(layer.bias.shape))
    with th.no_grad():
        layer.weight.copy_(th.as_tensor(weight, dtype=th.float32))
        layer.bias.copy_(th.as_tensor(bias, dtype=th.float32))
    return weight.astype(np.float32).astype(np.float64), bias.astype(np.float32).astype(np.float64)


def assert_estimate(model: Any, observations: np.ndarray, actions: np.ndarray, expected: np.ndarray, of_actions: bool) -> None:
    found = value_estimate(model, "test")
    assert found.of_actions is of_actions
    values = found.estimate(observations, actions)
    assert values.shape == (len(observations),)
    np.testing.assert_allclose(values, expected, rtol=1e-5, atol=1e-5)


def test_dqn_q_net_of_the_action() -> None:
    model = DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]), seed=0)
    weight, bias = set_random_linear(model.q_net.q_net[0], seed=1)
    actions = np.array([0, 1, 1, 0, 1, 0])
    q_values = CARTPOLE_OBS @ weight.T + bias
    assert_estimate(model, CARTPOLE_OBS, actions, q_values[np.arange(6), actions], of_actions=True)


def test_qrdqn_mean_of_the_quantiles() -> None:
    model = QRDQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[], n_quantiles=3), seed=0)
    weight, bias = set_random_linear(model.quantile_net.quantile_net[0], seed=2)
    actions = np.array([1, 1, 0, 0, 1, 0])
    # the output is laid out (n_quantiles, n_actions); Q is the mean over the quantiles
    quantiles = (CARTPOLE_OBS @ weight.T + bias).reshape(6, 3, 2)
    assert_estimate(model, CARTPOLE_OBS, actions, quantiles.mean(axis=1)[np.arange(6), actions], of_actions=True)


@pytest.mark.parametrize("algo_class", [SAC, TD3, DDPG])
def test_continuous_critics_min_over_the_critics_of_the_scaled_action(algo_class: type[Any]) -> None:
    model = algo_class("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]), seed=0)
    critics = [set_random_linear(q_network[0], seed=3 + i) for i, q_network in enumerate(model.critic.q_networks)]
    assert len(critics) == (1 if algo_class is DDPG else 2)
    inputs = np.concatenate([PENDULUM_OBS, TORQUES / 2.0], axis=1)
    q_values = np.stack([(inputs @ weight.T + bias)[:, 0] for weight, bias in critics])
    assert_estimate(model, PENDULUM_OBS, TORQUES, q_values.min(axis=0), of_actions=True)


@pytest.mark.parametrize("algo_class", [A2C, PPO])
def test_actor_critic_state_value(algo_class: type[Any]) -> None:
    model = algo_class("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[]), seed=0)
    weight, bias = set_random_linear(model.policy.value_net, seed=5)
    values = (CARTPOLE_OBS @ weight.T + bias)[:, 0]
    # V(s): the actions are ignored
    assert_estimate(model, CARTPOLE_OBS, np.zeros(6, dtype=np.int64), values, of_actions=False)
    assert_estimate(model, CARTPOLE_OBS, np.ones(6, dtype=np.int64), values, of_actions=False)


def test_q_of_actions() -> None:
    q_values = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(q_of_actions(q_values, np.array([2, 0])), [3.0, 4.0])
    # the actions of Discrete(3, start=5), a column of actions
    np.testing.assert_array_equal(q_of_actions(q_values, np.array([[6], [7]]), start=5), [2.0, 6.0])


# ---- the protocol ---------------------------------------------------------------------------------------------------


class ActionValues:
    """A model of no known class with ``Q(s, a) = sum(s) + 10 a`` and ``V(s) = -1``."""

    def action_value(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return observations.sum(axis=1) + 10.0 * np.asarray(actions).reshape(-1)

    @property
    def state_value(self) -> Callable[[np.ndarray], np.ndarray]:
        return lambda observations: -np.ones(len(observations))


class StateValues:
    """A model of no known class with ``V(s) = 2 sum(s)``, or with no estimate (``state_value`` None)."""

    def __init__(self, has_critic: bool):
        self.has_critic = has_critic

    @property
    def state_value(self) -> Callable[[np.ndarray], np.ndarray] | None:
        return (lambda observations: 2.0 * observations.sum(axis=1)) if self.has_critic else None


def test_a_model_of_the_protocol_answers_itself_action_values_first() -> None:
    model = ActionValues()
    assert isinstance(model, ActionValueModel) and isinstance(model, StateValueModel)
    actions = np.arange(6)
    assert_estimate(model, CARTPOLE_OBS, actions, CARTPOLE_OBS.sum(axis=1) + 10.0 * actions, of_actions=True)


def test_a_model_of_the_protocol_with_a_state_value() -> None:
    model = StateValues(has_critic=True)
    assert not isinstance(model, ActionValueModel) and isinstance(model, StateValueModel)
    assert_estimate(model, CARTPOLE_OBS, np.zeros(6), 2.0 * CARTPOLE_OBS.sum(axis=1), of_actions=False)


def test_the_protocol_comes_before_the_table() -> None:
    class DQNWithItsOwnEstimate(DQN):
        def action_value(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
            return np.full(len(observations), 7.0)

    model = DQNWithItsOwnEstimate("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]), seed=0)
    assert_estimate(model, CARTPOLE_OBS, np.zeros(6, dtype=np.int64), np.full(6, 7.0), of_actions=True)


def test_our_algorithms_implement_the_protocol() -> None:
    fqi = FQI("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8]), seed=0)
    qlearning = QLearning("TabularPolicy", "FrozenLake-v1", seed=0)
    critic = REINFORCE("MlpPolicy", "CartPole-v1", baseline="value", policy_kwargs=dict(net_arch=[8]), seed=0)
    assert isinstance(fqi, ActionValueModel) and isinstance(qlearning, ActionValueModel)
    assert not isinstance(critic, ActionValueModel) and isinstance(critic, StateValueModel)
    assert find_value_estimate(fqi) == (fqi.action_value, True)
    assert find_value_estimate(qlearning) == (qlearning.action_value, True)
    found = find_value_estimate(critic)
    assert found is not None and found.of_actions is False
    assert critic.state_value is not None
    np.testing.assert_array_equal(found.estimate(CARTPOLE_OBS, np.zeros(6)), critic.state_value(CARTPOLE_OBS))


def test_a_none_state_value_is_no_estimate() -> None:
    model = StateValues(has_critic=False)
    assert isinstance(model, StateValueModel) and find_value_estimate(model) is None
    reinforce = REINFORCE("MlpPolicy", "CartPole-v1", baseline="mean", seed=0)
    assert reinforce.state_value is None and find_value_estimate(reinforce) is None


@pytest.mark.parametrize(
    "make_model, name",
    [
        (lambda: StateValues(has_critic=False), "StateValues"),
        (lambda: object(), "object"),
        (lambda: REINFORCE("MlpPolicy", "CartPole-v1", baseline="none", seed=0), "REINFORCE"),
        # TQC's critics are not SB3's ContinuousCritic; a recurrent policy's V(s) needs its hidden state
        (lambda: TQC("MlpPolicy", "Pendulum-v1", buffer_size=100, seed=0), "TQC"),
        (lambda: RecurrentPPO("MlpLstmPolicy", "CartPole-v1", seed=0), "RecurrentPPO"),
    ],
)
def test_unsupported_models_are_refused(make_model: Callable[[], Any], name: str) -> None:
    model = make_model()
    assert find_value_estimate(model) is None
    with pytest.raises(ValueError, match=rf"QValueBiasCallback does not support {name}: supported are DQN, QR-DQN, FQI"):
        value_estimate(model, "QValueBiasCallback")
