"""Offline datasets as SB3 replay buffers: local Minari datasets and saved SB3 replay buffers."""

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim, get_obs_shape
from stable_baselines3.common.save_util import load_from_pkl

from sb3_course.common.checks import DATASET_ID, is_dataset_id, require
from sb3_course.common.safe_load import UnsafeFileError


def _check_spaces(name: str, observation_space: spaces.Space, action_space: spaces.Space, buffer: ReplayBuffer) -> None:
    for kind, expected, found in [
        ("observation", observation_space, buffer.observation_space),
        ("action", action_space, buffer.action_space),
    ]:
        if expected != found:
            raise ValueError(f"The dataset {name!r} has the {kind} space {found}, but the env has {expected}")


def _check_arrays(name: str, observation_space: spaces.Space, action_space: spaces.Space, buffer: ReplayBuffer) -> None:
    """:raises ValueError: when an array of ``buffer`` is not of the shape its spaces give (an edited or foreign pickle)"""
    rows = (buffer.buffer_size, buffer.n_envs)
    obs_shapes = get_obs_shape(observation_space)
    expected: dict[str, tuple[Any, tuple[int, ...]]] = {}
    for field in ("observations", "next_observations"):
        arrays = getattr(buffer, field, None)
        if isinstance(obs_shapes, dict):
            for key, shape in obs_shapes.items():
                array = arrays.get(key) if isinstance(arrays, dict) else None
                expected[f"{field}[{key!r}]"] = (array, (*rows, *shape))
        elif not (field == "next_observations" and buffer.optimize_memory_usage):
            expected[field] = (arrays, (*rows, *obs_shapes))
    expected["actions"] = (getattr(buffer, "actions", None), (*rows, get_action_dim(action_space)))
    for field in ("rewards", "dones", "timeouts"):
        expected[field] = (getattr(buffer, field, None), rows)
    for field, (array, shape) in expected.items():
        if not isinstance(array, np.ndarray) or array.shape != shape:
            found = f"of shape {array.shape}" if isinstance(array, np.ndarray) else f"a {type(array).__name__}"
            raise ValueError(
                f"The dataset {name!r} does not match its spaces {observation_space}, {action_space}: "
                f"{field} {found}, expected an array of shape {shape}"
            )
    if not (isinstance(buffer.pos, (int, np.integer)) and 0 <= buffer.pos <= buffer.buffer_size):
        raise ValueError(f"The dataset {name!r} has pos={buffer.pos!r}: expected an integer in [0, {buffer.buffer_size}]")


def check_dataset(dataset: Any, allow_none: bool = False) -> None:
    """:raises ValueError: unless ``dataset`` is a replay buffer, the path of a ``.pkl`` one or a Minari dataset id"""
    valid = (dataset is None and allow_none) or isinstance(dataset, ReplayBuffer)
    if isinstance(dataset, (str, Path)):
        valid = str(dataset).endswith(".pkl") or is_dataset_id(str(dataset))
    accepted = f"{'None, ' if allow_none else ''}a ReplayBuffer, the path of a saved one (.pkl) or {DATASET_ID}"
    require(dict(dataset=dataset), valid, "dataset", accepted)


def load_minari_episodes(dataset_id: str) -> "object":
    """
    :param dataset_id: id of a local Minari dataset (under ``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``)
    :return: the ``MinariDataset``
    """
    import minari

    local = sorted(minari.list_local_datasets())
    if dataset_id not in local:
        root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
        raise ValueError(
            f"No local Minari dataset {dataset_id!r} (looked in {root}); local datasets: {local or 'none'}. "
            "Record one with `sb3-course collect --env ENV --random --n-steps N --dataset-id ID`."
        )
    return minari.load_dataset(dataset_id)


def minari_to_replay_buffer(
    dataset_id: str, observation_space: spaces.Space, action_space: spaces.Space, device: th.device | str = "cpu"
) -> ReplayBuffer:
    """
    Copy every transition of a local Minari dataset into a replay buffer of exactly its size.

    ``s'`` of step ``t`` is observation ``t + 1`` of the episode (Minari stores ``T + 1`` observations);
    ``terminations`` become ``dones`` and ``truncations`` SB3's ``timeouts``, so that truncation is not termination.
    ``Box`` actions are scaled to ``[-1, 1]``, as SB3's off-policy algorithms store them.

    :param dataset_id: id of a local Minari dataset
    :param observation_space: the env's observation space, which the dataset's must equal
    :param action_space: the env's action space, which the dataset's must equal
    :param device: device of the buffer's samples
    :return: a full ``ReplayBuffer`` (``DictReplayBuffer`` for ``Dict`` observations) with ``n_envs=1``
    """
    dataset = load_minari_episodes(dataset_id)
    for kind, expected, found in [
        ("observation", observation_space, dataset.observation_space),  # type: ignore[attr-defined]
        ("action", action_space, dataset.action_space),  # type: ignore[attr-defined]
    ]:
        if expected != found:
            raise ValueError(f"The dataset {dataset_id!r} has the {kind} space {found}, but the env has {expected}")
    episodes = list(dataset.iterate_episodes())  # type: ignore[attr-defined]
    n_transitions = int(sum(len(episode) for episode in episodes))
    if n_transitions == 0:
        raise ValueError(f"The dataset {dataset_id!r} holds no transition")
    buffer_class = DictReplayBuffer if isinstance(observation_space, spaces.Dict) else ReplayBuffer
    buffer = buffer_class(n_transitions, observation_space, action_space, device=device, n_envs=1)  # type: ignore[arg-type]

    def stacked(key: str | None, first: bool) -> np.ndarray:
        def part(episode: "object") -> np.ndarray:
            obs = episode.observations if key is None else episode.observations[key]  # type: ignore[attr-defined]
            return obs[:-1] if first else obs[1:]

        return np.concatenate([part(episode) for episode in episodes])

    if isinstance(buffer, DictReplayBuffer):
        for key in buffer.observations:
            buffer.observations[key][:, 0] = stacked(key, True).reshape(buffer.observations[key][:, 0].shape)
            buffer.next_observations[key][:, 0] = stacked(key, False).reshape(buffer.next_observations[key][:, 0].shape)
    else:
        buffer.observations[:, 0] = stacked(None, True).reshape(buffer.observations[:, 0].shape)
        buffer.next_observations[:, 0] = stacked(None, False).reshape(buffer.next_observations[:, 0].shape)
    actions = np.concatenate([episode.actions for episode in episodes])
    if isinstance(action_space, spaces.Box):
        low, high = action_space.low, action_space.high
        actions = 2.0 * ((actions - low) / (high - low)) - 1.0
    buffer.actions[:, 0] = actions.reshape(buffer.actions[:, 0].shape)
    buffer.rewards[:, 0] = np.concatenate([episode.rewards for episode in episodes])
    buffer.dones[:, 0] = np.concatenate([episode.terminations for episode in episodes])
    buffer.timeouts[:, 0] = np.concatenate([episode.truncations for episode in episodes])
    buffer.full, buffer.pos = True, 0
    return buffer


def read_pickled_buffer(path: str | Path, device: th.device | str = "cpu") -> ReplayBuffer:
    """
    Un-pickle a replay buffer saved with ``model.save_replay_buffer``: this runs whatever the file holds, so only for a
    file you trust.

    :param path: the ``.pkl`` file
    :param device: device of the buffer's samples
    :return: the buffer (a SB3 ``ReplayBuffer``)
    """
    if not Path(path).is_file():
        raise ValueError(f"No replay buffer file {str(path)!r}")
    try:
        buffer = load_from_pkl(path)
    except Exception as error:
        raise ValueError(f"Could not read the replay buffer {str(path)!r}: {error}") from error
    if not isinstance(buffer, ReplayBuffer):
        raise ValueError(f"{str(path)!r} holds a {type(buffer).__name__}, not a SB3 ReplayBuffer")
    buffer.device = th.device(device)  # the buffer's device after load (SB3 #1561)
    return buffer


def check_buffer(buffer: ReplayBuffer) -> None:
    """:raises ValueError: unless ``buffer`` holds transitions, without ``optimize_memory_usage``"""
    if buffer.size() == 0:
        raise ValueError("The replay buffer holds no transition")
    if buffer.optimize_memory_usage:
        raise ValueError(
            "Replay buffers with optimize_memory_usage=True are not supported: s' is wrong at truncation (SB3 #934)"
        )


def load_dataset(
    dataset: str | Path | ReplayBuffer,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    device: th.device | str = "cpu",
    allow_pickle: bool = False,
) -> ReplayBuffer:
    """
    :param dataset: a replay buffer, the path of one saved with ``model.save_replay_buffer`` (``.pkl``), or the id
        of a local Minari dataset
    :param observation_space: the env's observation space, which the dataset's must equal
    :param action_space: the env's action space, which the dataset's must equal
    :param device: device of the buffer's samples
    :param allow_pickle: read a ``.pkl`` file, which un-pickles (runs) what it holds: only for a file you trust
    :return: the dataset as a replay buffer
    :raises UnsafeFileError: for a ``.pkl`` file without ``allow_pickle``
    """
    check_dataset(dataset)
    if isinstance(dataset, ReplayBuffer):
        buffer = dataset
    elif str(dataset).endswith(".pkl"):
        if Path(dataset).is_file() and not allow_pickle:
            raise UnsafeFileError(
                f"Refusing to un-pickle the replay buffer {str(dataset)!r}: a pickle runs code. If you trust it, convert "
                f"it once with `sb3-course convert-buffer {dataset} --dataset-id ID` and use the Minari dataset ID, "
                "or pass allow_pickle=True (`sb3-course train --algo fqi ... --allow-pickle`)"
            )
        buffer = read_pickled_buffer(dataset, device)
    else:
        return minari_to_replay_buffer(str(dataset), observation_space, action_space, device)
    name = str(dataset) if not isinstance(dataset, ReplayBuffer) else "replay buffer"
    _check_spaces(name, observation_space, action_space, buffer)
    _check_arrays(name, observation_space, action_space, buffer)
    check_buffer(buffer)
    return buffer
