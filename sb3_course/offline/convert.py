"""
A replay buffer pickled by SB3 (``model.save_replay_buffer``), turned once into a local Minari dataset, which is then
read, and can be shared, without un-pickling anything (the command: ``sb3-course convert-buffer``).
"""

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_course.common.obs import Observation, join, take
from sb3_course.offline.datasets import check_buffer, read_pickled_buffer


def _same_rows(first: Observation, second: Observation) -> np.ndarray:
    """:return: for each row, whether ``first`` and ``second`` hold the same observation"""
    if isinstance(first, dict):
        return np.logical_and.reduce([_same_rows(first[key], second[key]) for key in first])  # type: ignore[index]
    return np.all((first == second).reshape(len(first), -1), axis=1)


def replay_buffer_episodes(buffer: ReplayBuffer) -> list[Any]:
    """
    Split a replay buffer into Minari episode buffers, env column by env column, oldest transition first. An episode
    ends where SB3 marked the transition done, where ``s'`` is not the next observation, and at the end of the column
    (then truncated). ``Box`` actions are unscaled from SB3's ``[-1, 1]`` to the env's bounds.

    :param buffer: a SB3 replay buffer of shape (steps, n_envs, ...)
    :return: ``minari.data_collector.EpisodeBuffer`` s holding every transition once
    """
    from minari.data_collector import EpisodeBuffer

    order = np.roll(np.arange(buffer.size()), -buffer.pos) if buffer.full else np.arange(buffer.size())
    obs_space, action_space = buffer.observation_space, buffer.action_space
    episodes = []
    for env in range(buffer.n_envs):

        def column(array: Any, space: spaces.Space, env: int = env) -> Any:
            if isinstance(space, spaces.Dict):
                return {key: column(array[key], space[key]) for key in array}
            return array[order, env].reshape(len(order), *(space.shape or ()))

        obs, next_obs = column(buffer.observations, obs_space), column(buffer.next_observations, obs_space)
        actions = column(buffer.actions, action_space)
        if isinstance(action_space, spaces.Box):
            actions = action_space.low + 0.5 * (actions + 1.0) * (action_space.high - action_space.low)
        dones, timeouts = buffer.dones[order, env] > 0, buffer.timeouts[order, env] > 0
        cut = ~np.append(_same_rows(take(next_obs, slice(0, -1)), take(obs, slice(1, None))), False)
        ends = np.flatnonzero(dones | cut)
        for first, last in zip([0, *(ends[:-1] + 1)], ends, strict=True):
            rows = slice(first, last + 1)
            episodes.append(
                EpisodeBuffer(
                    observations=join([take(obs, rows), take(next_obs, slice(last, last + 1))]),
                    actions=actions[rows],
                    rewards=list(buffer.rewards[order, env][rows]),
                    terminations=list(dones[rows] & ~timeouts[rows]),
                    # an episode cut where the buffer's stream breaks is truncated there
                    truncations=list(timeouts[rows] | (cut[rows] & ~dones[rows])),
                )
            )
    return episodes


def convert_buffer(path: str | Path, dataset_id: str, env_id: str | None = None) -> Any:
    """
    Turn a pickled SB3 replay buffer into a local Minari dataset, once: this un-pickles (runs) the file, so only for
    a file you trust; the dataset can then be shared and read without running anything.

    :param path: the ``.pkl`` file saved with ``model.save_replay_buffer``
    :param dataset_id: the Minari dataset id to create, ``namespace/name-vN``
    :param env_id: the env it was collected in (stored in the dataset's metadata)
    :return: the ``MinariDataset``, holding every transition of the buffer
    """
    import minari

    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"A local Minari dataset {dataset_id!r} already exists: choose another id or delete it")
    buffer = read_pickled_buffer(path)
    check_buffer(buffer)
    return minari.create_dataset_from_buffers(
        dataset_id,
        replay_buffer_episodes(buffer),
        env=env_id,
        observation_space=buffer.observation_space,
        action_space=buffer.action_space,
        algorithm_name=f"converted from {Path(path).name}",
        jpeg_encoding=False,  # lossless
    )
