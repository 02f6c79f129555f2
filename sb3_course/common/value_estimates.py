"""
The value-estimate protocol: how a callback asks a model for ``Q(s, a)`` or ``V(s)`` without knowing its class.

A model answers for itself by implementing :class:`ActionValueModel` (``action_value(observations, actions)``) or
:class:`StateValueModel` (``state_value``, None when it has no estimate); the stock Stable-Baselines3 / sb3-contrib
classes, which do not, are answered by one table, :data:`STOCK_ESTIMATES`. :func:`value_estimate` is the one lookup
the callbacks use (see docs/algorithms/callbacks.md).
"""

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import QRDQN
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3 import DQN
from stable_baselines3.common.policies import ActorCriticPolicy, ContinuousCritic

from sb3_course.common.obs import Observation

__all__ = [
    "STOCK_ESTIMATES",
    "ActionValueModel",
    "StateValueModel",
    "ValueEstimate",
    "find_value_estimate",
    "q_of_actions",
    "value_estimate",
]

# (observations of a VecEnv, the actions taken in them) -> Q(s_i, a_i) or V(s_i) of each, shape (batch,)
Estimate = Callable[[Any, np.ndarray], np.ndarray]


@runtime_checkable
class ActionValueModel(Protocol):
    """A model with an action-value estimate."""

    def action_value(self, observations: Observation, actions: np.ndarray) -> np.ndarray:
        """
        :param observations: a batch as a ``VecEnv`` returns them (an array or a dict of arrays), not normalized by
            ``VecNormalize`` beyond what the env did
        :param actions: the actions as the env receives them (``Box``: in its bounds, unscaled; ``Discrete``: its
            integers, ``start`` included)
        :return: ``Q(s_i, a_i)``, shape ``(batch,)``
        """
        ...


@runtime_checkable
class StateValueModel(Protocol):
    """A model that may have a state-value estimate."""

    @property
    def state_value(self) -> Callable[[Observation], np.ndarray] | None:
        """``observations -> V(s_i)``, shape ``(batch,)``, the observations as for ``action_value``; None: no estimate"""
        ...


class ValueEstimate(NamedTuple):
    """A model's value estimate, as the callbacks use it."""

    #: ``(observations, actions) -> Q(s_i, a_i)``, or ``V(s_i)`` with the actions ignored; shape ``(batch,)``
    estimate: Estimate
    #: True: ``Q(s, a)``; False: ``V(s)``
    of_actions: bool


def q_of_actions(q_values: np.ndarray, actions: np.ndarray, start: int = 0) -> np.ndarray:
    """
    :param q_values: ``Q(s_i, .)``, shape ``(batch, n_actions)``
    :param actions: the discrete actions ``a_i`` (``start``: the first action of the space)
    :return: ``Q(s_i, a_i)``, shape ``(batch,)``
    """
    indices = np.asarray(actions).reshape(-1).astype(np.int64) - start
    return q_values[np.arange(len(indices)), indices]


# ---- the stock classes ----------------------------------------------------------------------------------------------


def _dqn_q_values(model: Any) -> Estimate:
    policy = model.policy

    def q_net(obs: Any, actions: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return q_of_actions(model.q_net(policy.obs_to_tensor(obs)[0]).cpu().numpy(), actions)

    return q_net


def _mean_of_quantiles(model: Any) -> Estimate:
    policy = model.policy

    def quantiles(obs: Any, actions: np.ndarray) -> np.ndarray:
        with th.no_grad():
            # (batch, n_quantiles, n_actions) -> the mean of the quantiles is Q
            return q_of_actions(model.quantile_net(policy.obs_to_tensor(obs)[0]).mean(dim=1).cpu().numpy(), actions)

    return quantiles


def _has_continuous_critics(model: Any) -> bool:
    return isinstance(getattr(model, "critic", None), ContinuousCritic) and isinstance(model.action_space, spaces.Box)


def _min_over_critics(model: Any) -> Estimate:
    policy, critics = model.policy, model.critic

    def twin_critics(obs: Any, actions: np.ndarray) -> np.ndarray:
        # the critics take the actions scaled to [-1, 1]; the min is what their targets use (DDPG has one critic)
        scaled = th.as_tensor(policy.scale_action(np.asarray(actions)), device=model.device, dtype=th.float32)
        with th.no_grad():
            return th.cat(critics(policy.obs_to_tensor(obs)[0], scaled), dim=1).min(dim=1).values.cpu().numpy()

    return twin_critics


def _has_state_value_critic(model: Any) -> bool:
    policy = getattr(model, "policy", None)
    return isinstance(policy, ActorCriticPolicy) and not isinstance(policy, RecurrentActorCriticPolicy)


def _critic_state_values(model: Any) -> Estimate:
    policy = model.policy

    def state_value(obs: Any, actions: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return policy.predict_values(policy.obs_to_tensor(obs)[0]).flatten().cpu().numpy()

    return state_value


class StockEstimate(NamedTuple):
    """One row of :data:`STOCK_ESTIMATES`."""

    #: the models of the row
    applies: Callable[[Any], bool]
    #: the model -> its estimate from its networks
    make: Callable[[Any], Estimate]
    #: True: ``Q(s, a)``; False: ``V(s)``
    of_actions: bool


#: the value estimates of the stock classes that do not implement the protocol; the first row that applies is used
STOCK_ESTIMATES: list[StockEstimate] = [
    # DQN: q_net(s)[a]
    StockEstimate(lambda model: isinstance(model, DQN), _dqn_q_values, of_actions=True),
    # QR-DQN: the mean of the quantiles of a
    StockEstimate(lambda model: isinstance(model, QRDQN), _mean_of_quantiles, of_actions=True),
    # SAC / TD3 / DDPG: min_i Q_i(s, a), a scaled to [-1, 1]
    StockEstimate(_has_continuous_critics, _min_over_critics, of_actions=True),
    # A2C / PPO, any non-recurrent ActorCriticPolicy: V(s)
    StockEstimate(_has_state_value_critic, _critic_state_values, of_actions=False),
]


# ---- the lookup -----------------------------------------------------------------------------------------------------


def _stock_estimate(model: object, of_actions: bool) -> ValueEstimate | None:
    for row in STOCK_ESTIMATES:
        if row.of_actions == of_actions and row.applies(model):
            return ValueEstimate(row.make(model), of_actions)
    return None


def find_value_estimate(model: object) -> ValueEstimate | None:
    """
    The model's value estimate: ``Q(s, a)`` where it has one, else ``V(s)``; for each, the model's own answer (the
    protocol) where it implements it, else the table's.

    :param model: any model: a stock class of the table, or anything that implements the protocol
    :return: its estimate, None when it has none
    """
    if isinstance(model, ActionValueModel):
        return ValueEstimate(model.action_value, of_actions=True)
    stock = _stock_estimate(model, of_actions=True)
    if stock is not None:
        return stock
    if isinstance(model, StateValueModel):
        state_value = model.state_value
        if state_value is None:
            return None
        return ValueEstimate(lambda observations, actions: state_value(observations), of_actions=False)
    return _stock_estimate(model, of_actions=False)


def value_estimate(model: object, asked_by: str) -> ValueEstimate:
    """
    :func:`find_value_estimate`, or a ``ValueError`` naming what is supported.

    :param model: any model
    :param asked_by: who asks (the error message's first word)
    :return: the model's estimate
    """
    found = find_value_estimate(model)
    if found is None:
        raise ValueError(
            f"{asked_by} does not support {type(model).__name__}: supported are DQN, QR-DQN, FQI, SAC, TD3, "
            "DDPG and the tabular QLearning/SARSA/ExpectedSARSA (Q(s, a)), and actor-critic models with a "
            "state-value critic: A2C, PPO, REINFORCE with baseline='value' (V(s)); any other model can "
            "implement action_value(observations, actions) or state_value "
            "(sb3_course.common.value_estimates)"
        )
    return found
