"""Gymnasium wrappers for the lectures' toy problems, usable from a zoo yml (``env_wrapper: sb3_course.wrappers.X``)."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["OneHotObservation"]


class OneHotObservation(gym.ObservationWrapper[np.ndarray, Any, Any]):
    """
    ``Discrete(n)`` observation ``s`` -> the one-hot vector ``e_s``, a float32 ``Box(0, 1, (n,))``, so that
    function approximators (REINFORCE, FQI, stock DQN / PPO) run on the toy-text envs; a linear function of ``e_s``
    is a table (``w . e_s = w[s]``), the setting where tabular results carry over exactly.

    (gymnasium's ``FlattenObservation`` also one-hot encodes a ``Discrete`` space, but as an int64 Box.)

    :param env: an env with a ``Discrete`` observation space (``start`` other than 0 allowed)
    """

    def __init__(self, env: gym.Env):
        space = env.observation_space
        if not isinstance(space, spaces.Discrete):
            raise ValueError(
                f"OneHotObservation needs a Discrete observation space, got {space} "
                f"(env {env.spec.id if env.spec is not None else env})"
            )
        super().__init__(env)
        self._start = int(space.start)
        self._eye = np.eye(int(space.n), dtype=np.float32)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(int(space.n),), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        # a fresh array per step: callers may keep or modify it
        return self._eye[int(observation) - self._start].copy()
