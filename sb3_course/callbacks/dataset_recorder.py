"""Every transition an algorithm collects, written to a local Minari dataset."""

import os
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper, VecFrameStack, VecNormalize, VecTransposeImage

from sb3_course.common.checks import require, require_bool, require_dataset_id, require_int
from sb3_course.common.episodes import Episode, EpisodeBuffer
from sb3_course.common.eval_env import first_env_spec, rebuildable_spec
from sb3_course.common.interrupt import critical_section, defer_sigint
from sb3_course.common.obs import Observation, add_batch_dim, copy_obs, join

__all__ = ["DatasetRecorderCallback"]


def _in_space_dtype(obs: Any, space: spaces.Space) -> Observation:
    """The array(s) in the space's dtype (un-normalized terminal observations come as float64)."""
    if isinstance(space, spaces.Dict):
        return {key: _in_space_dtype(obs[key], subspace) for key, subspace in space.spaces.items()}  # type: ignore[misc]
    return np.asarray(obs, dtype=space.dtype)


def _minari_buffer(episode: Episode, observation_space: spaces.Space, action_space: spaces.Space) -> Any:
    """:return: Minari's ``EpisodeBuffer`` of the episode (``T + 1`` observations, ``s_T`` last; ``T`` of the rest)"""
    from minari.data_collector import EpisodeBuffer as MinariEpisodeBuffer

    terminations, truncations = np.zeros(len(episode), dtype=bool), np.zeros(len(episode), dtype=bool)
    terminations[-1], truncations[-1] = episode.terminated, episode.truncated
    observations = join([episode.observations, add_batch_dim(episode.final_observation)])
    return MinariEpisodeBuffer(
        observations=_in_space_dtype(observations, observation_space),
        actions=_in_space_dtype(episode.actions, action_space),
        rewards=episode.rewards,
        terminations=terminations,
        truncations=truncations,
    )


@contextmanager
def _datasets_root(root: Path) -> Iterator[None]:
    """Point Minari's ``MINARI_DATASETS_PATH`` at ``root`` for the block (Minari finds its folders only there)."""
    saved = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if saved is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = saved


class DatasetRecorderCallback(BaseCallback):
    """
    Record every transition the algorithm collects, in every env of its ``VecEnv``, into a local Minari dataset
    (under ``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), written with Minari's own API. It loads back with
    :func:`sb3_course.offline.datasets.load_dataset`, e.g. as the offline dataset of ``FQI(..., dataset=dataset_id)``:
    the experience of one algorithm becomes the offline dataset of another.

    Works with every algorithm that fires the callback after each env step with its locals (SB3's on- and
    off-policy loops, REINFORCE, FQI online, the tabular ones). It records the observations the model acted on
    closed by the terminal observation, the actions the env received, the rewards and the end flags; under
    ``VecNormalize`` the original observations and rewards. Finished episodes are written every ``flush_every``
    transitions; at the end of each ``learn()`` call everything is written, the running episodes as truncated. See
    docs/algorithms/callbacks.md for what exactly is written.

    Nothing is lost on Ctrl-C: :meth:`close` writes everything recorded up to the last finished step, and our
    algorithms' ``learn()`` and ``sb3-course train`` call it when training is interrupted (wherever the callback is
    in the list). Each write is atomic: the dataset is created in a hidden folder then renamed into place, and each
    later write goes to a copy of its files, renamed over them (the episode count last), so the dataset on disk is
    always a complete one; a SIGINT waits for the end of the write (and of the env step being recorded). The copy
    costs one read of the dataset per write: raise ``flush_every`` for very large (image) datasets.

    A ``dataset_id`` that already exists is refused when training starts, unless this same callback created it: a
    second ``learn()`` call with the same callback appends to the dataset.

    :param dataset_id: Minari dataset id, ``(namespace/)name-vN``, e.g. ``"cartpole/ppo-v0"``
    :param flush_every: write the finished episodes once they hold this many transitions
    :param algorithm_name: stored in the metadata; None: the model's class name
    :param author: stored in the metadata
    :param author_email: stored in the metadata
    :param code_permalink: stored in the metadata
    :param description: stored in the metadata; None: a line naming the algorithm and the env
    :param jpeg_encoding: let Minari store image observations as JPEG (lossy); False: raw arrays
    :param verbose: 0 no output, 1 a line per write
    """

    def __init__(
        self,
        dataset_id: str,
        flush_every: int = 10_000,
        algorithm_name: str | None = None,
        author: str | None = None,
        author_email: str | None = None,
        code_permalink: str | None = None,
        description: str | None = None,
        jpeg_encoding: bool = False,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        self.dataset_id = dataset_id
        self.flush_every = flush_every
        self.algorithm_name = algorithm_name
        self.metadata = dict(author=author, author_email=author_email, code_permalink=code_permalink)
        self.description = description
        self.jpeg_encoding = jpeg_encoding
        require_dataset_id(self, "dataset_id")
        require_int(self, "flush_every", 1)
        require_bool(self, "jpeg_encoding")
        require_int(self, "verbose", 0)
        texts = dict(algorithm_name=algorithm_name, description=description, **self.metadata)
        for name, text in texts.items():
            require(texts, text is None or isinstance(text, str), name, "None or a string")
        self.dataset: Any = None
        self.n_flushes = 0
        self.n_episodes_written = 0
        self.n_steps_written = 0
        # the episodes being recorded, and the observation each env is in (the next step's s_t)
        self._episodes: EpisodeBuffer | None = None
        self._last_obs: Observation | None = None
        # the finished episodes not written yet, as Minari buffers
        self._finished: list[Any] = []
        self._n_finished_steps = 0
        self._normalize: VecNormalize | None = None

    def _init_callback(self) -> None:
        from minari.storage.datasets_root_dir import get_dataset_path

        name = type(self.model).__name__
        if getattr(self.model, "offline", False):
            raise ValueError(f"DatasetRecorderCallback has nothing to record: this {name} learns offline (dataset=)")
        if self.dataset is None and os.path.exists(get_dataset_path(self.dataset_id)):
            root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
            raise ValueError(
                f"A local Minari dataset {self.dataset_id!r} already exists (in {root}): choose another "
                "dataset_id or delete it (minari.delete_dataset)"
            )
        self._normalize = self.model.get_vec_normalize_env()
        self._check_normalize_is_outermost()

    def _check_normalize_is_outermost(self) -> None:
        normalize, env = self._normalize, self.training_env
        while normalize is not None and env is not normalize:
            assert isinstance(env, VecEnvWrapper)
            if isinstance(env, (VecFrameStack, VecTransposeImage)) or env.observation_space != normalize.observation_space:
                raise ValueError(
                    f"DatasetRecorderCallback records the original observations of VecNormalize, but "
                    f"{type(env).__name__} changes them on top of it: record without VecNormalize"
                )
            env = env.venv

    def _on_training_start(self) -> None:
        defer_sigint()  # a Ctrl-C waits for the end of the step being recorded and of a write, then closes this
        critical_section.open_recorders.add(self)
        last_obs = self.model._last_obs if self._normalize is None else self._normalize.get_original_obs()
        if last_obs is None:
            raise ValueError(f"DatasetRecorderCallback: {type(self.model).__name__} has no last observation")
        # as the VecEnv gives them; no reward dtype forced
        self._episodes = EpisodeBuffer(self.training_env.num_envs, self.model.observation_space, reward_dtype=None)
        self._last_obs = copy_obs(last_obs)

    def _env_actions(self) -> np.ndarray:
        """
        The actions the env received at this step: the loop's ``env_actions`` where its ``actions`` are not those
        (the tabular loop: table indices), else the Box actions clipped (on-policy) or ``actions`` (off-policy: unscaled).
        """
        for key in ("env_actions", "clipped_actions"):
            if key in self.locals:
                return self.locals[key]
        return self.locals["actions"]

    def _check_locals(self) -> None:
        missing = [key for key in ("new_obs", "rewards", "dones", "infos", "actions") if key not in self.locals]
        if missing:
            raise ValueError(
                f"DatasetRecorderCallback needs the per-step locals of a collection loop (missing: {', '.join(missing)}); "
                f"{type(self.model).__name__} does not fire the callback that way"
            )

    def _on_step(self) -> bool:
        if self.n_calls == 1:  # the locals are those of the same loop at every step
            self._check_locals()
        assert self._episodes is not None, "the recording starts when training starts"
        new_obs, rewards = self.locals["new_obs"], self.locals["rewards"]
        if self._normalize is not None:
            new_obs, rewards = self._normalize.get_original_obs(), self._normalize.get_original_reward()
        # copied: they are kept until the episodes end, and vec envs or loops may reuse their arrays
        actions, rewards = np.array(self._env_actions()), np.array(rewards)
        # the step and the observation it ends in are recorded together, or not at all
        with critical_section:
            self._episodes.add(self._last_obs, actions, rewards, self.locals["dones"], self.locals["infos"])
            self._last_obs = copy_obs(new_obs)
            self._keep_finished(ended_in_env=True)
        if self._n_finished_steps >= self.flush_every:
            self.flush()
        return True

    def _keep_finished(self, ended_in_env: bool) -> None:
        """
        Move the finished episodes to the ones to write.

        :param ended_in_env: they ended in the env, their ``s_T`` from the infos (False: cut by the end of training)
        """
        assert self._episodes is not None
        for episode in self._episodes.pop_finished():
            if ended_in_env and self._normalize is not None:
                # VecNormalize normalized it in the infos
                episode.final_observation = self._normalize.unnormalize_obs(episode.final_observation)
            self._finished.append(_minari_buffer(episode, self.model.observation_space, self.model.action_space))
            self._n_finished_steps += len(episode)

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """
        Write everything recorded so far, the running episodes cut at the last finished step (as truncated): what
        the end of ``learn()`` does, and what an interrupted one does (see :mod:`sb3_course.common.interrupt`).
        Idempotent (the zoo calls it again); a later ``learn()`` with this callback records on into the same dataset.
        """
        critical_section.open_recorders.discard(self)
        with critical_section:
            if self._episodes is not None:
                assert self._last_obs is not None
                self._episodes.cut(self._last_obs)
                self._keep_finished(ended_in_env=False)
                self._episodes = None
            self.flush()

    def flush(self) -> None:
        """Write the finished episodes buffered so far (creating the dataset at the first write), atomically."""
        if not self._finished:
            return
        with critical_section:
            buffers, self._finished = self._finished, []
            try:
                self.dataset = self._create(buffers) if self.dataset is None else self._append(buffers)
            except BaseException:
                self._finished = buffers + self._finished  # not written: kept for the next write
                raise
            n_steps = int(sum(len(buffer) for buffer in buffers))
            self.n_flushes += 1
            self.n_episodes_written += len(buffers)
            self.n_steps_written += n_steps
            self._n_finished_steps = 0
        if self.verbose >= 1:
            print(f"Wrote {len(buffers)} episodes ({n_steps} steps) to the Minari dataset {self.dataset_id!r}")

    def _create(self, buffers: list[Any]) -> Any:
        """Create the dataset in a hidden folder of the datasets root (Minari lists none), then rename it into place."""
        import minari
        from minari.dataset.minari_dataset import parse_dataset_id
        from minari.namespace import create_namespace, list_local_namespaces
        from minari.storage.datasets_root_dir import get_dataset_path

        root, final = get_dataset_path(), get_dataset_path(self.dataset_id)
        staging = root / f".{self.dataset_id.replace('/', '--')}.creating"
        shutil.rmtree(staging, ignore_errors=True)  # left by a killed run
        try:
            with _datasets_root(staging), warnings.catch_warnings():
                # Minari asks for metadata we may not have (author, code_permalink, ...)
                warnings.filterwarnings("ignore", message=r".*(is set to None|env_spec is None)", category=UserWarning)
                minari.create_dataset_from_buffers(
                    dataset_id=self.dataset_id,
                    buffer=buffers,
                    env=self._dataset_env_spec(),
                    algorithm_name=self.algorithm_name or type(self.model).__name__,
                    observation_space=self.model.observation_space,
                    action_space=self.model.action_space,
                    description=self.description or self._default_description(),
                    jpeg_encoding=self.jpeg_encoding,
                    **self.metadata,  # type: ignore[arg-type]
                )
            namespace = parse_dataset_id(self.dataset_id)[0]
            if namespace is not None and namespace not in list_local_namespaces():
                create_namespace(namespace)
            os.rename(staging / self.dataset_id, final)  # a folder to a new name: atomic
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return minari.MinariDataset(final / "data")

    def _append(self, buffers: list[Any]) -> Any:
        """
        Append to a copy of the dataset's files, then rename the copies over them: the data file first, the metadata
        (which says how many episodes the data file holds) last, so the folder always reads as a complete dataset.
        """
        import minari
        from minari.dataset.minari_storage import METADATA_FILE_NAME, MinariStorage

        data = Path(self.dataset.storage.data_path)
        staging = data.with_name(".data.appending")  # hidden, beside data/
        shutil.rmtree(staging, ignore_errors=True)  # left by a killed run
        try:
            shutil.copytree(data, staging)
            MinariStorage.read(staging).update_episodes(buffers)
            for name in sorted(os.listdir(staging), key=lambda name: name == METADATA_FILE_NAME):
                os.replace(staging / name, data / name)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return minari.MinariDataset(data)

    def _dataset_env_spec(self) -> EnvSpec | None:
        """The training env's spec, with its recorded wrappers, for the metadata (None when it cannot be re-made)."""
        spec = first_env_spec(self.training_env)
        rebuilt = rebuildable_spec(spec, keep_monitor=False) if spec is not None else None
        if rebuilt is None:
            return None
        try:
            rebuilt.to_json()
            gym.make(rebuilt).close()
        except Exception:
            return None
        return rebuilt

    def _default_description(self) -> str:
        spec = first_env_spec(self.training_env)
        env_name = spec.id if spec is not None else "an env without a registered id"
        return (
            f"Every transition collected by {type(self.model).__name__} while it trained on {env_name} "
            f"({self.training_env.num_envs} envs), recorded by sb3_course.callbacks.DatasetRecorderCallback; "
            "episodes still running at the end of a learn() call are cut there, as truncated"
        )
