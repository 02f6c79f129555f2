"""
A ``VecEnv``'s stream of steps split into the episodes of each env: REINFORCE's rollouts, the episodes of the
Q-bias evaluation and the transitions of the dataset recorder all come out of :class:`EpisodeBuffer`.
"""

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_course.common.obs import Observation, final_observation, is_truncated, take


def _column(steps: list[Any], env_idx: int) -> Any:
    """
    :param steps: one array per step (or dict of arrays), env first
    :return: ``np.stack`` of the steps' entries ``env_idx`` (of each key of a dict), as ``np.array`` of their list
        builds it: the same array, without ``np.stack``'s work per step (200 steps of CartPole-v1's 8 envs: 172 ->
        49 us for the observations, 154 -> 13 us for the actions)
    """
    if isinstance(steps[0], dict):
        return {key: _column([step[key] for step in steps], env_idx) for key in steps[0]}
    return np.array([step[env_idx] for step in steps])


@dataclass
class Episode:
    """
    One finished episode of one env.

    :param observations: ``s_0 .. s_{T-1}``, stacked on the first axis (a dict of such arrays for ``Dict`` spaces);
        None when the buffer was given no observations
    :param actions: ``a_0 .. a_{T-1}`` as they were added (REINFORCE: as sampled, before clipping to the bounds)
    :param rewards: ``r_0 .. r_{T-1}``
    :param terminated: the episode reached a terminal state; False when a time limit (or the caller) cut it off
    :param final_observation: ``s_T``, the observation after the last step (never the reset observation)
    :param extras: the other per-step values added with the steps (e.g. the value estimates of the Q-bias callback),
        by name, each stacked on the first axis
    :param env_index: the env of the ``VecEnv`` that ran the episode
    """

    observations: Observation | None
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    final_observation: Observation
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    env_index: int = 0

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def truncated(self) -> bool:
        return not self.terminated


class EpisodeBuffer:
    """
    Collects the steps of every env of a ``VecEnv`` and hands out the finished episodes, env by env.

    Steps are stored as the ``VecEnv`` returns them (one array for all envs, no per-env work at each step, no copy);
    when an env's episode ends, its column of the steps since the episode began becomes an :class:`Episode`. An
    episode still running when the finished ones are popped stays here and is continued by the next steps: each step
    is stored exactly once and no episode is dropped (except by :meth:`reset`, called when the env is reset).

    :param n_envs: number of envs of the ``VecEnv``
    :param observation_space: the envs' observation space
    :param reward_dtype: dtype of the episodes' rewards; None: that of the rewards added
    """

    def __init__(self, n_envs: int, observation_space: spaces.Space, reward_dtype: type | None = np.float32):
        self.n_envs = n_envs
        self.observation_space = observation_space
        self.reward_dtype = reward_dtype
        self._clear()

    @property
    def n_finished(self) -> int:
        """Number of finished episodes waiting to be used."""
        return len(self.finished)

    @property
    def n_pending_steps(self) -> int:
        """Number of stored steps of episodes that are still running."""
        return int(np.sum(self._offset + len(self._rewards) - self._first_step))

    @property
    def n_stored_steps(self) -> int:
        """Number of steps stored (each one of every env): at least the length of any running episode."""
        return len(self._rewards)

    def longest_running(self) -> tuple[int, int]:
        """:return: the env whose running episode has the most steps, and that number of steps"""
        lengths = self._offset + len(self._rewards) - self._first_step
        env_idx = int(lengths.argmax())
        return env_idx, int(lengths[env_idx])

    def reset(self) -> int:
        """
        Forget everything (the envs were reset, so running episodes cannot be continued).

        :return: the number of steps of unfinished episodes that were discarded
        """
        n_discarded = self.n_pending_steps
        self._clear()
        return n_discarded

    def _clear(self) -> None:
        self.finished: list[Episode] = []
        self._observations: list[Observation | None] = []
        self._actions: list[np.ndarray] = []
        self._rewards: list[np.ndarray] = []
        self._extras: dict[str, list[np.ndarray]] = {}
        # _first_step: index (in the lists above, shifted by _offset) of the first step of each env's running episode
        self._offset = 0
        self._first_step = np.zeros(self.n_envs, dtype=np.int64)

    def add(
        self,
        observations: Observation | None,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
        **extras: np.ndarray,
    ) -> None:
        """
        Store one step of every env; close the episodes that ended.

        :param observations: ``s_t`` of every env (the observation the action was chosen from); None: not stored
        :param actions: ``a_t`` of every env
        :param rewards: ``r_t`` of every env
        :param dones: whether ``s_{t+1}`` ended the episode (terminated or truncated)
        :param infos: the ``VecEnv``'s infos, holding ``terminal_observation`` and ``TimeLimit.truncated``
        :param extras: other values of every env at this step, by name (the same names at every step)
        """
        self._observations.append(observations)
        self._actions.append(actions)
        self._rewards.append(rewards)
        for name, values in extras.items():
            self._extras.setdefault(name, []).append(values)
        for env_idx in np.flatnonzero(dones):
            info = infos[env_idx]
            # the VecEnv already reset this env: s_T is in the info dict, not in the next observation
            self._close(int(env_idx), final_observation(info), terminated=not is_truncated(info))

    def cut(self, observations: Observation) -> None:
        """
        End every running episode that has at least one step here, as truncated (the caller stops the stream, e.g.
        at the end of training); they join the finished ones.

        :param observations: the current observation of every env (``s_T`` of the cut episodes)
        """
        for env_idx in np.flatnonzero(self._first_step < self._offset + len(self._rewards)):
            self._close(int(env_idx), take(observations, env_idx), terminated=False)

    def _close(self, env_idx: int, final_obs: Observation, terminated: bool) -> None:
        steps = slice(self._first_step[env_idx] - self._offset, len(self._rewards))
        observations = self._observations[steps]
        episode = Episode(
            observations=None if observations[0] is None else _column(observations, env_idx),
            actions=_column(self._actions[steps], env_idx),
            rewards=np.array([rewards[env_idx] for rewards in self._rewards[steps]], dtype=self.reward_dtype),
            terminated=terminated,
            final_observation=final_obs,
            extras={name: np.stack([values[env_idx] for values in column[steps]]) for name, column in self._extras.items()},
            env_index=env_idx,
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
        for column in self._extras.values():
            del column[:n_unused]
        self._offset += n_unused
        return episodes
