"""
An env without a time limit whose episodes never end, registered on import (also ``--gym-packages eval_bound_envs``
in a training subprocess): the env of tests/test_eval_bound.py.

An episode longer than :data:`GUARD_STEPS` (twice the default bound) raises, so that an evaluation that is not
bounded fails instead of running forever.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

GUARD_STEPS = 20_000
#: Discrete(2) observations (the tabular methods), and a Box of CartPole-v1's shape (a CartPole dataset's models)
ENDLESS, ENDLESS_BOX = "EvalBoundEndless-v0", "EvalBoundEndlessBox-v0"


class EndlessEnv(gym.Env):
    """Reward 1 at every step, never terminated; no ``max_episode_steps`` in its registration."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012

    def __init__(self, box: bool = False, render_mode: str | None = None):
        self.observation_space: spaces.Space = spaces.Box(-1.0, 1.0, (4,), np.float32) if box else spaces.Discrete(2)
        self.action_space = spaces.Discrete(2)
        self.render_mode = render_mode
        self.t = 0

    def _obs(self) -> Any:
        return np.zeros(4, dtype=np.float32) if isinstance(self.observation_space, spaces.Box) else 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self.t += 1
        if self.t > GUARD_STEPS:
            raise RuntimeError(f"EndlessEnv: an episode ran {GUARD_STEPS} steps, the evaluation is not bounded")
        return self._obs(), 1.0, False, False, {}

    def render(self) -> np.ndarray:
        return np.zeros((16, 16, 3), dtype=np.uint8)


for env_id, kwargs in ((ENDLESS, {}), (ENDLESS_BOX, {"box": True})):
    if env_id not in gym.registry:
        gym.register(env_id, entry_point="eval_bound_envs:EndlessEnv", kwargs=kwargs, reward_threshold=1.0)
