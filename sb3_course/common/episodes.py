"""Storage of complete episodes collected from a ``VecEnv``, for Monte-Carlo methods."""

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

Observation = np.ndarray | dict[str, np.ndarray]


@dataclass
class Episode:
    """
    One finished episode of one env.

    :param observations: ``s_0 .. s_{T-1}``, stacked on the first axis (a dict of such arrays for ``Dict`` spaces)
    :param actions: ``a_0 .. a_{T-1}`` as sampled by the policy (before clipping to the action bounds)
    :param rewards: ``r_0 .. r_{T-1}``
    :param terminated: the episode reached a terminal state; False when a time limit cut it off
    :param final_observation: ``s_T``, the observation after the last step (never the reset observation)
    """

    observations: Observation
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    final_observation: Observation

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def truncated(self) -> bool:
        return not self.terminated


def _stack(items: list[Any]) -> Observation:
    if isinstance(items[0], dict):
        return {key: np.stack([item[key] for item in items]) for key in items[0]}
    return np.stack(items)


def _index(obs: Observation, env_idx: int) -> Observation:
    if isinstance(obs, dict):
        return {key: value[env_idx] for key, value in obs.items()}
    return obs[env_idx]


class EpisodeBuffer:
    """
    Collects the steps of every env of a ``VecEnv`` and hands out the finished episodes, env by env.

    Steps are stored as the ``VecEnv`` returns them (one array for all envs, no per-env work at each step); when an
    env's episode ends, its column of the steps since the episode began becomes an :class:`Episode`. An episode still
    running when an update happens stays here and is continued by the next rollout: each step is stored exactly once
    and no episode is dropped (except by :meth:`reset`, called when the env is reset).

    :param n_envs: number of envs of the ``VecEnv``
    :param observation_space: the envs' observation space
    """

    def __init__(self, n_envs: int, observation_space: spaces.Space):
        self.n_envs = n_envs
        self.observation_space = observation_space
        self.finished: list[Episode] = []
        self._observations: list[Observation] = []
        self._actions: list[np.ndarray] = []
        self._rewards: list[np.ndarray] = []
        # _first_step: index (in the lists above, shifted by _offset) of the first step of each env's running episode
        self._offset = 0
        self._first_step = np.zeros(n_envs, dtype=np.int64)

    @property
    def n_finished(self) -> int:
        """Number of finished episodes waiting to be used."""
        return len(self.finished)

    @property
    def n_pending_steps(self) -> int:
        """Number of stored steps of episodes that are still running."""
        return int(np.sum(self._offset + len(self._rewards) - self._first_step))

    def reset(self) -> int:
        """
        Forget everything (the envs were reset, so running episodes cannot be continued).

        :return: the number of steps of unfinished episodes that were discarded
        """
        n_discarded = self.n_pending_steps
        self.__init__(self.n_envs, self.observation_space)  # type: ignore[misc]
        return n_discarded

    def add(
        self,
        observations: Observation,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        Store one step of every env; close the episodes that ended.

        :param observations: ``s_t`` of every env (the observation the action was chosen from)
        :param actions: ``a_t`` of every env
        :param rewards: ``r_t`` of every env
        :param dones: whether ``s_{t+1}`` ended the episode (terminated or truncated)
        :param infos: the ``VecEnv``'s infos, holding ``terminal_observation`` and ``TimeLimit.truncated``
        """
        self._observations.append(observations)
        self._actions.append(actions)
        self._rewards.append(rewards)
        for env_idx in np.flatnonzero(dones):
            self._finish(int(env_idx), infos[env_idx])

    def _finish(self, env_idx: int, info: dict[str, Any]) -> None:
        # the VecEnv already reset this env: s_T is in the info dict, not in the next observation
        final_observation = info.get("terminal_observation")
        if final_observation is None:
            raise ValueError(f"env {env_idx} ended an episode without 'terminal_observation' in its info: use a SB3 VecEnv")
        steps = slice(self._first_step[env_idx] - self._offset, len(self._rewards))
        episode = Episode(
            observations=_stack([_index(obs, env_idx) for obs in self._observations[steps]]),
            actions=np.stack([actions[env_idx] for actions in self._actions[steps]]),
            rewards=np.array([rewards[env_idx] for rewards in self._rewards[steps]], dtype=np.float32),
            terminated=not info.get("TimeLimit.truncated", False),
            final_observation=final_observation,
        )
        self.finished.append(episode)
        self._first_step[env_idx] = self._offset + len(self._rewards)

    def pop_finished(self) -> list[Episode]:
        """
        :return: the finished episodes, in the order they finished; they are removed from the buffer
        """
        episodes, self.finished = self.finished, []
        # drop the steps that no running episode needs any more
        n_unused = int(self._first_step.min()) - self._offset
        del self._observations[:n_unused], self._actions[:n_unused], self._rewards[:n_unused]
        self._offset += n_unused
        return episodes
