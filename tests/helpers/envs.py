"""
Toy envs (any spaces, shifted ``Discrete`` starts, NaN observations, never-ending, a rewarded chain), wrappers that
count or record the steps, and the look-ups of what they recorded under vec env wrappers.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv


def first_coordinate(action: Any) -> float:
    """The first coordinate of an action of any space, as a float (a reward that depends on the action)."""
    return float(np.asarray(action, dtype=np.float64).ravel()[0])


class SpaceEnv(gym.Env):
    """
    Random observations of any space, reward the first coordinate of the action; asserts that every action it receives
    belongs to its action space, and counts the steps.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, ep_length: int = 10):
        self.observation_space = observation_space
        self.action_space = action_space
        self.ep_length = ep_length
        self.t = 0
        self.n_steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        assert self.action_space.contains(action), f"{action!r} is not in {self.action_space}"
        self.t += 1
        self.n_steps += 1
        return self.observation_space.sample(), first_coordinate(action), self.t >= self.ep_length, False, {}


class ShiftedSpacesEnv(gym.Env):
    """``Discrete(3, start=10)`` observations, ``Discrete(2, start=-1)`` actions; reward 1 for action -1 in state 11."""

    def __init__(self) -> None:
        self.observation_space = spaces.Discrete(3, start=10)
        self.action_space = spaces.Discrete(2, start=-1)
        self.s = 10

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        assert self.action_space.contains(action), action
        reward = float(self.s == 11 and action == -1)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, reward, False, False, {}


class NanAfterEnv(gym.Env):
    """Observations ``[a, a]`` (``a`` the first action coordinate), then a NaN (or inf) one at step ``bad_step``."""

    def __init__(
        self,
        action_space: spaces.Space | None = None,
        bad_step: int = 1_000_000,
        bad_value: float = np.nan,
        ep_length: int = 5,
    ):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32) if action_space is None else action_space
        self.bad_step = bad_step
        self.bad_value = bad_value
        self.ep_length = ep_length
        self.n_steps = 0
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        self.n_steps += 1
        obs = np.full(2, first_coordinate(action), dtype=np.float32)
        if self.n_steps == self.bad_step:
            obs[0] = self.bad_value
        return obs, -(first_coordinate(action) ** 2), self.t >= self.ep_length, False, {}


class NeverEndingEnv(gym.Env):
    """Reward 1 forever, constant observation: V(s) = 1 / (1 - gamma) for an infinite horizon."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(1, dtype=np.float32), 1.0, False, False, {}


class CountSteps(gym.Wrapper):
    """Counts the calls of ``step`` (and ``reset``) of the wrapped env."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.n_steps = 0
        self.n_resets = 0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        self.n_steps += 1
        return super().step(action)

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        self.n_resets += 1
        return super().reset(**kwargs)


class StepLog(gym.Wrapper):
    """Records every episode the env runs: the observations, the actions it received, rewards and the end flags."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = super().reset(**kwargs)
        self.episodes.append(dict(observations=[obs], actions=[], rewards=[], terminated=False, truncated=False))
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        episode = self.episodes[-1]
        episode["observations"].append(obs)
        episode["actions"].append(np.array(action))
        episode["rewards"].append(reward)
        episode["terminated"], episode["truncated"] = terminated, truncated
        return obs, reward, terminated, truncated, info

    def finished(self) -> list[dict[str, Any]]:
        return [episode for episode in self.episodes if episode["terminated"] or episode["truncated"]]


class RewardedChainEnv(gym.Env):
    """
    States 0 -> 1 -> 2 -> 3 (terminal) whatever the action; reward 1 for the second action, 0 for the first. No spec.

    :param action_start: the first action (``Discrete(2, start=action_start)``)
    """

    observation_space = spaces.Discrete(4)

    def __init__(self, action_start: int = 0):
        self.action_space = spaces.Discrete(2, start=action_start)
        self.action_start = action_start

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.state = 0
        return self.state, {}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict]:
        self.state += 1
        return self.state, float(action == self.action_start + 1), self.state == 3, False, {}


def logged_env(env_id: str = "CartPole-v1", seed: int = 0, **make_kwargs: Any) -> DummyVecEnv:
    """A one-env eval env whose episodes are recorded by a ``StepLog`` (see ``step_log``)."""
    env = DummyVecEnv([lambda: Monitor(StepLog(gym.make(env_id, **make_kwargs)))])
    env.seed(seed)
    return env


def step_log(env: VecEnv, index: int = 0) -> StepLog:
    """:return: the ``StepLog`` layer of sub-env ``index`` (of the ``DummyVecEnv`` under the vec env wrappers)"""
    layer = vec_env_of(env).envs[index]
    while not isinstance(layer, StepLog):
        layer = layer.env  # type: ignore[attr-defined]
    return layer


def logged_episodes(env: VecEnv) -> list[dict[str, Any]]:
    """Every episode with at least one step that the ``StepLog`` sub-envs of ``env`` ran (the base ``DummyVecEnv``)."""
    return [episode for i in range(env.num_envs) for episode in step_log(env, i).episodes if episode["actions"]]


def dataset_episodes(dataset_id: str) -> list[Any]:
    """The episodes of a local Minari dataset."""
    import minari

    return list(minari.load_dataset(dataset_id).iterate_episodes())


def vec_env_of(env: VecEnv) -> DummyVecEnv:
    """The base ``DummyVecEnv`` under vec env wrappers."""
    while not isinstance(env, DummyVecEnv):
        env = env.venv  # type: ignore[attr-defined]
    return env
