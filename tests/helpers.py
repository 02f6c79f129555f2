"""Test helpers shared by several test files (imported as ``from helpers import ...``: pytest puts tests/ on the path)."""

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class StopAfter(BaseCallback):
    """Returns False at its ``n_calls``-th call; counts the calls that come after it (there must be none)."""

    def __init__(self, n_calls: int):
        super().__init__()
        self.stop_at = n_calls
        self.calls_after_stop = 0

    def _on_step(self) -> bool:
        if self.n_calls > self.stop_at:
            self.calls_after_stop += 1
        return self.n_calls < self.stop_at


class CaptureWriter(KVWriter):
    """Keeps every dump of the logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))

    def close(self) -> None:
        pass


class NeverEndingEnv(gym.Env):
    """Reward 1 forever, constant observation: V(s) = 1 / (1 - gamma) for an infinite horizon."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(1, dtype=np.float32), 1.0, False, False, {}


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
