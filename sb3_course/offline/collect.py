"""Record a local Minari dataset by running a policy (a saved SB3 model, or uniform random actions) in an env."""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_course.common.checks import require_dataset_id, require_float, require_int
from sb3_course.common.obs import add_batch_dim


def collect_dataset(
    env_id: str,
    dataset_id: str,
    n_steps: int,
    model: BaseAlgorithm | None = None,
    epsilon: float = 0.0,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    algorithm_name: str | None = None,
) -> Any:
    """
    Run ``n_steps`` steps in ``env_id`` and record them with Minari's own ``DataCollector`` as a local dataset
    (under ``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), image observations as raw arrays.

    :param env_id: gymnasium env id
    :param dataset_id: Minari dataset id, ``namespace/name-vN`` (e.g. ``cartpole/dqn-v0``)
    :param n_steps: number of transitions to record (the last, unfinished episode is kept as truncated)
    :param model: policy to run greedily; ``None``: uniform random actions
    :param epsilon: probability of a uniform random action instead of the model's
    :param seed: seed of the env and of the random actions
    :param env_kwargs: keyword arguments of ``gym.make``
    :param algorithm_name: stored in the dataset's metadata
    :return: the ``MinariDataset``
    """
    import minari
    from minari import DataCollector

    arguments = dict(dataset_id=dataset_id, n_steps=n_steps, epsilon=epsilon, seed=seed)
    require_dataset_id(arguments, "dataset_id")
    require_int(arguments, "n_steps", 1)
    require_float(arguments, "epsilon", 0.0, 1.0)
    require_int(arguments, "seed", 0, 2**32 - 1)
    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"A local Minari dataset {dataset_id!r} already exists: choose another id or delete it")
    # raw arrays, as DatasetRecorderCallback and convert-buffer store them (Minari's default JPEG is lossy)
    env = DataCollector(gym.make(env_id, **(env_kwargs or {})), jpeg_encoding=False)
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for step in range(n_steps):
        if model is None or rng.random() < epsilon:
            action = env.action_space.sample()
        else:
            # a batch of one observation, then its action: what DummyVecEnv gives one env (an int for Discrete)
            actions, _ = model.predict(add_batch_dim(obs), deterministic=True)
            action = actions[0]
        obs, _, terminated, truncated, _ = env.step(action)
        if (terminated or truncated) and step < n_steps - 1:
            obs, _ = env.reset()
    name = algorithm_name or ("random" if model is None else type(model).__name__)
    dataset = env.create_dataset(dataset_id=dataset_id, algorithm_name=name, eval_env=env_id)
    env.close()
    return dataset
