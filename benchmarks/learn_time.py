"""
Wall-clock of ``learn()`` alone (no evaluation, no start-up), in-process, for FQI against the zoo's DQN on CartPole-v1.

    python benchmarks/learn_time.py --timesteps 25000 --repeats 3 [--fused-adam]

Each algorithm is built from its shipped CartPole-v1 hyperparameters (ours from ``hyperparams/fqi.yml``, DQN from the
zoo's ``dqn.yml``) on ``make_vec_env("CartPole-v1", n_envs=1, seed=0)``, one torch thread, and runs
``learn(timesteps)``. Runs alternate FQI, DQN, FQI, ... so that machine noise hits both alike; the ratio is taken per
repeat and of the medians. ``--fused-adam`` gives both ``optimizer_kwargs=dict(fused=True)``.
"""

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch as th
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI
from sb3_course.launcher.zoo import shipped_conf_file

ENV_ID = "CartPole-v1"
ALGOS: dict[str, type[BaseAlgorithm]] = {"fqi": FQI, "dqn": DQN}


def shipped_hyperparameters(algo: str) -> dict[str, Any]:
    path = shipped_conf_file(algo)
    hyperparams = dict(yaml.safe_load(Path(path).read_text())[ENV_ID])
    for key in ("n_timesteps", "policy", "n_envs"):
        hyperparams.pop(key, None)
    hyperparams["policy_kwargs"] = eval(hyperparams.get("policy_kwargs", "dict()"))
    return hyperparams


def learn_seconds(algo: str, timesteps: int, fused_adam: bool) -> float:
    hyperparams = shipped_hyperparameters(algo)
    if fused_adam:
        hyperparams["policy_kwargs"]["optimizer_kwargs"] = dict(fused=True)
    model = ALGOS[algo]("MlpPolicy", make_vec_env(ENV_ID, n_envs=1, seed=0), seed=0, device="cpu", **hyperparams)
    start = time.perf_counter()
    model.learn(timesteps)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=25_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fused-adam", action="store_true")
    args = parser.parse_args()
    th.set_num_threads(1)
    seconds: dict[str, list[float]] = {algo: [] for algo in ALGOS}
    for repeat in range(args.repeats):
        for algo in ALGOS:
            seconds[algo].append(round(learn_seconds(algo, args.timesteps, args.fused_adam), 2))
        print(json.dumps({"repeat": repeat, **{algo: values[-1] for algo, values in seconds.items()},
                          "ratio_fqi_dqn": round(seconds["fqi"][-1] / seconds["dqn"][-1], 3)}))  # fmt: skip
    medians = {algo: statistics.median(values) for algo, values in seconds.items()}
    print("MEDIANS", json.dumps(medians), f"ratio of medians fqi / dqn: {medians['fqi'] / medians['dqn']:.3f}")


if __name__ == "__main__":
    main()
