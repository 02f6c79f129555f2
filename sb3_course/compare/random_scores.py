"""
The return of the uniformly random policy, the 0 of the normalised scores: measured once (100 seeded episodes) and
shipped as ``random_scores.json`` for the classic envs, measured on the fly (and kept in ``OUT/random_scores.json``)
for any other env. Regenerate the shipped file with ``python -m sb3_course.compare.random_scores``.
"""

import importlib.resources
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_course.common.eval_bound import bound_eval_env

SHIPPED_ENVS = (
    "CartPole-v1",
    "Acrobot-v1",
    "MountainCar-v0",
    "Pendulum-v1",
    "LunarLander-v3",
    "FrozenLake-v1",
    "CliffWalking-v1",
)
N_EPISODES = 100
SEED = 0
FILE_NAME = "random_scores.json"


def measure_random_score(env_id: str, n_episodes: int = N_EPISODES, seed: int = SEED) -> dict[str, Any]:
    """
    Play ``n_episodes`` episodes of uniformly random actions in ``gym.make(env_id)`` (the env as the zoo evaluates
    it, time limit included, or the evaluation bound where it has none), seeded: the first reset with ``seed``, the
    action space with ``seed``.

    :param env_id: the environment id
    :param n_episodes: number of episodes
    :param seed: the seed
    :return: ``mean`` and ``std`` of the episode returns, ``n_episodes``, ``seed``
    """
    env = bound_eval_env(gym.make(env_id))
    env.action_space.seed(seed)
    returns = []
    for episode in range(n_episodes):
        env.reset(seed=seed if episode == 0 else None)
        episode_return, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            episode_return += float(reward)
            done = terminated or truncated
        returns.append(episode_return)
    env.close()
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)), "n_episodes": n_episodes, "seed": seed}


def shipped_random_scores() -> dict[str, dict[str, Any]]:
    """:return: the shipped random scores, per env id"""
    return json.loads((importlib.resources.files("sb3_course.compare") / FILE_NAME).read_text())


def random_scores(env_ids: Iterable[str], out: Path | None = None) -> dict[str, dict[str, Any]]:
    """
    The random policy's score of each env: shipped, else read from ``OUT/random_scores.json``, else measured now
    (and written there).

    :param env_ids: the envs
    :param out: the comparison's folder (None: measure without keeping)
    :return: per env id, as :func:`measure_random_score`
    """
    known = shipped_random_scores()
    path = None if out is None else Path(out) / FILE_NAME
    measured: dict[str, dict[str, Any]] = json.loads(path.read_text()) if path is not None and path.is_file() else {}
    scores = {}
    for env_id in env_ids:
        if env_id not in known and env_id not in measured:
            print(f"Measuring the random policy's return on {env_id} ({N_EPISODES} episodes)")
            measured[env_id] = measure_random_score(env_id)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(measured, indent=1, sort_keys=True))
        scores[env_id] = known[env_id] if env_id in known else measured[env_id]
    return scores


def write_shipped_random_scores(path: Path | None = None) -> None:
    """
    Measure the random scores of ``SHIPPED_ENVS`` and write them to the package's ``random_scores.json``.

    :param path: where to write (default: the package file)
    """
    path = path or Path(__file__).with_name(FILE_NAME)
    scores = {env_id: measure_random_score(env_id) for env_id in SHIPPED_ENVS}
    path.write_text(json.dumps(scores, indent=1) + "\n")
    print(f"Wrote {path}")


if __name__ == "__main__":
    write_shipped_random_scores()
