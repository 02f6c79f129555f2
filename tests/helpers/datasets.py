"""
A hand-made offline dataset (six transitions: terminations, truncations, both), its replay buffer and the offline
FQI on it, with linear Q-functions whose weights can be set.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from helpers.networks import FlattenBatchNormDropoutExtractor
from sb3_course import FQI

OBS_SPACE_2D = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
# (s, a, r, s', done, timeout): a transition inside an episode, a termination, truncations (which bootstrap),
# and done with timeout=False although the episode also hit its limit (terminated and truncated: terminal)
ROWS = [
    ((0.1, 0.2), 0, 1.0, (0.3, -0.4), False, False),
    ((0.3, -0.4), 2, 0.5, (-0.5, 0.6), True, False),
    ((0.7, 0.1), 1, -1.0, (0.2, 0.9), True, True),
    ((-0.2, -0.8), 0, 2.0, (0.9, -0.9), False, False),
    ((0.4, 0.4), 1, 0.0, (-0.6, -0.1), True, True),
    ((-0.9, 0.5), 2, 0.25, (0.5, 0.5), True, False),
]
# the scaled Box action stored for each row (in [-1, 1]^2)
BOX_ACTIONS = [(-1.0, 0.5), (0.2, -0.3), (1.0, 1.0), (-0.5, 0.0), (0.0, -1.0), (0.7, 0.9)]
DISCRETE_3 = spaces.Discrete(3)
# asymmetric bounds: the buffer holds actions scaled to [-1, 1]
BOX_2D = spaces.Box(low=np.array([0.0, -2.0], dtype=np.float32), high=np.array([4.0, 2.0], dtype=np.float32))


class NeverStepped(gym.Env):
    """Holds the spaces of a dataset; an offline algorithm may reset it but never step it."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        assert isinstance(self.observation_space, spaces.Box)
        return np.zeros(self.observation_space.shape, dtype=self.observation_space.dtype), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        raise AssertionError("offline FQI stepped the env")


def hand_made_buffer(action_space: spaces.Space, n_envs: int = 1) -> ReplayBuffer:
    """The ROWS, added as SB3's off-policy algorithms add them (Box actions already scaled)."""
    # (buffer_size counts transitions over all envs)
    buffer = ReplayBuffer(len(ROWS), OBS_SPACE_2D, action_space, device="cpu", n_envs=n_envs)
    for start in range(0, len(ROWS), n_envs):
        rows = list(range(start, start + n_envs))
        obs = np.array([ROWS[i][0] for i in rows], dtype=np.float32)
        next_obs = np.array([ROWS[i][3] for i in rows], dtype=np.float32)
        if isinstance(action_space, spaces.Discrete):
            actions = np.array([[ROWS[i][1]] for i in rows])
        else:
            actions = np.array([BOX_ACTIONS[i] for i in rows], dtype=np.float32)
        rewards = np.array([ROWS[i][2] for i in rows], dtype=np.float32)
        dones = np.array([ROWS[i][4] for i in rows])
        infos = [{"TimeLimit.truncated": ROWS[i][5]} for i in rows]
        buffer.add(obs, next_obs, actions, rewards, dones, infos)
    assert buffer.full
    return buffer


def hand_made_fqi(action_space: spaces.Space, n_envs: int = 1, gamma: float = 0.9, **kwargs: Any) -> FQI:
    """An offline FQI on the hand-made dataset, with linear Q-functions (no hidden layer) whose weights can be set."""
    params: dict[str, Any] = dict(
        dataset=hand_made_buffer(action_space, n_envs),
        gamma=gamma,
        n_iterations=1,
        gradient_steps=3,
        batch_size=4,
        learning_rate=1e-2,
        policy_kwargs=dict(net_arch=[]),
        device="cpu",
        seed=0,
    )
    if isinstance(action_space, spaces.Box):
        # wide first CEM distribution: the corners, where a linear Q is maximal, are sampled (clipped) every time
        params["policy_kwargs"] = dict(net_arch=[], cem_initial_std=3.0, cem_population=64)
    params.update(kwargs)
    return FQI("MlpPolicy", NeverStepped(OBS_SPACE_2D, action_space), **params)


def hand_made_batch_norm_fqi(kind: str, **kwargs: Any) -> FQI:
    """``hand_made_fqi`` whose networks have a ``FlattenBatchNormDropoutExtractor`` (``kind``: discrete or box)."""
    action_space = DISCRETE_3 if kind == "discrete" else BOX_2D
    policy_kwargs: dict[str, Any] = dict(net_arch=[8], features_extractor_class=FlattenBatchNormDropoutExtractor)
    if kind == "box":
        policy_kwargs.update(cem_population=8, cem_iterations=2)
    return hand_made_fqi(action_space, policy_kwargs=policy_kwargs, **kwargs)
