"""
Throughput of REINFORCE against SB3's A2C on CartPole-v1, measured in the same run.

    python benchmarks/throughput.py --timesteps 100000 --repeats 3

Each algorithm trains with its shipped hyperparameters for CartPole-v1 (ours from ``hyperparams/reinforce.yml``, A2C
from the zoo's ``a2c.yml``: 8 envs each) and the same ``net_arch=[64, 64]``, on the same ``DummyVecEnv`` set-up, one
torch thread. fps = environment steps / wall-clock seconds of ``learn()``, updates included (what SB3 logs as
``time/fps``). Runs alternate A2C, REINFORCE, A2C, ... so that machine noise hits both alike; the ratio is taken per
repeat and of the medians.
"""

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th
import yaml
from rl_zoo3.utils import linear_schedule
from stable_baselines3 import A2C
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import REINFORCE
from sb3_course.launcher.zoo import shipped_conf_file

ENV_ID = "CartPole-v1"
ALGOS = {"a2c": A2C, "reinforce": REINFORCE}


def shipped_hyperparameters(algo: str) -> dict[str, Any]:
    """The CartPole-v1 entry of the algorithm's shipped yml, as constructor kwargs (plus ``n_envs``)."""
    path = shipped_conf_file(algo)
    hyperparams = dict(yaml.safe_load(Path(path).read_text())[ENV_ID])
    del hyperparams["n_timesteps"], hyperparams["policy"]
    if isinstance(hyperparams.get("learning_rate"), str):
        hyperparams["learning_rate"] = linear_schedule(hyperparams["learning_rate"].removeprefix("lin_"))
    hyperparams["policy_kwargs"] = dict(net_arch=[64, 64])
    return hyperparams


def learn_fps(algo_class: type, timesteps: int, seed: int, **kwargs: Any) -> float:
    """:return: env steps per wall-clock second of ``learn(timesteps)``, with the shipped CartPole-v1 entry"""
    hyperparams = shipped_hyperparameters("reinforce" if algo_class is REINFORCE else "a2c")
    env = make_vec_env(ENV_ID, n_envs=hyperparams.pop("n_envs"), seed=seed)
    model = algo_class("MlpPolicy", env, seed=seed, device="cpu", **hyperparams, **kwargs)
    start = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def measure(algo: str, timesteps: int, seed: int) -> float:
    return learn_fps(ALGOS[algo], timesteps, seed)


def alternated(
    doc: str, names: list[str], measure: Callable[[str, int, int], float]
) -> tuple[dict[str, list[float]], dict[str, float]]:
    """
    Parses ``--timesteps`` / ``--repeats``, then measures every name in turn, repeat after repeat (seed = repeat), with
    one torch thread.

    :return: the fps of every name per repeat, and their medians
    """
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    th.set_num_threads(1)
    fps: dict[str, list[float]] = {name: [] for name in names}
    width = max(len(name) for name in names) + 1
    for repeat in range(args.repeats):
        for name in names:
            fps[name].append(measure(name, args.timesteps, repeat))
            print(f"{name:{width}s} repeat {repeat}: {fps[name][-1]:8.0f} fps", flush=True)
    return fps, {name: sorted(values)[len(values) // 2] for name, values in fps.items()}


def main() -> None:
    fps, median = alternated(__doc__ or "", list(ALGOS), measure)
    ratios = [r / a for r, a in zip(fps["reinforce"], fps["a2c"], strict=True)]
    print(json.dumps({"fps": fps, "ratio_per_repeat": ratios, "ratio_of_medians": median["reinforce"] / median["a2c"]}))


if __name__ == "__main__":
    main()
