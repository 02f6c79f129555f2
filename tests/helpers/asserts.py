"""Asserts on models and their states, and the seeded greedy action models are compared on."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from torch import nn


def cpu_state_dict(module: nn.Module) -> dict[str, th.Tensor]:
    return {name: tensor.detach().cpu().clone() for name, tensor in module.state_dict().items()}


def assert_same_state(expected: Any, actual: Any, where: str = "") -> None:
    """Recursive equality of (optimizer) state dicts: tensors with allclose, the rest with ==."""
    if isinstance(expected, th.Tensor):
        assert isinstance(actual, th.Tensor), where
        assert th.allclose(expected.cpu().float(), actual.cpu().float()), where
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and set(expected) == set(actual), where
        for key in expected:
            assert_same_state(expected[key], actual[key], f"{where}/{key}")
    elif isinstance(expected, list | tuple):
        assert len(expected) == len(actual), where
        for i, (item, other) in enumerate(zip(expected, actual, strict=True)):
            assert_same_state(item, other, f"{where}[{i}]")
    else:
        assert expected == actual, where


def assert_valid_action(action: Any, action_space: spaces.Space) -> None:
    """A single action as predict returns it: an array of the space's shape, in the space, of the space's dtype kind."""
    assert isinstance(action, np.ndarray)
    assert action.shape == action_space.shape
    assert action_space.contains(action), f"{action!r} is not in {action_space}"
    if isinstance(action_space, spaces.Box):
        # SB3: the action keeps the dtype of the action space (float64 included)
        assert action.dtype == action_space.dtype
    elif isinstance(action_space, spaces.Discrete | spaces.MultiDiscrete):
        assert np.issubdtype(action.dtype, np.integer)


def assert_finite_parameters(model: BaseAlgorithm) -> None:
    for name, param in model.policy.named_parameters():
        assert th.isfinite(param).all(), name


def greedy(model: Any, obs: Any) -> np.ndarray:
    """The deterministic action; CEM samples from torch's global generator: the same seed for every model compared."""
    th.manual_seed(123)
    return model.predict(obs, deterministic=True)[0]
