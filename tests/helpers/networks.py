"""Networks: a features extractor with batch norm and dropout that records its modes, and hand-set linear layers."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_course.common.ensemble import VectorizedLinear


class FlattenBatchNormDropoutExtractor(BaseFeaturesExtractor):
    """SB3's test extractor (flatten, batch norm, dropout) that also records the mode of each of its calls."""

    def __init__(self, observation_space: spaces.Space):
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.flatten = nn.Flatten()
        self.batch_norm = nn.BatchNorm1d(self._features_dim)
        self.dropout = nn.Dropout(0.5)
        # (training, grad enabled, batch size) of every forward
        self.calls: list[tuple[bool, bool, int]] = []

    def forward(self, observations: th.Tensor) -> th.Tensor:
        self.calls.append((self.training, th.is_grad_enabled(), len(observations)))
        return self.dropout(self.batch_norm(self.flatten(observations)))


def set_linear(layer: nn.Module, weight: Any, bias: Any, member: int | None = None) -> None:
    """
    Set a ``Linear`` layer's weight and bias by hand (reshaped to the layer's); of a ``VectorizedLinear``, those of
    its member ``member``.
    """
    if member is None:
        assert isinstance(layer, nn.Linear)
        layer_weight, layer_bias = layer.weight, layer.bias  # type: th.Tensor, th.Tensor
    else:
        assert isinstance(layer, VectorizedLinear)
        layer_weight, layer_bias = layer.weight[member], layer.bias[member]
    with th.no_grad():
        layer_weight.copy_(th.as_tensor(np.asarray(weight, dtype=np.float32).reshape(layer_weight.shape)))
        layer_bias.copy_(th.as_tensor(np.asarray(bias, dtype=np.float32).reshape(layer_bias.shape)))
