"""
Throughput of REINFORCE against SB3's A2C on CartPole-v1, measured in the same run (same machine, same moment).

    python benchmarks/throughput.py --n-envs 8 --timesteps 50000 --repeats 3

Both use ``net_arch=[64, 64]`` and the same ``DummyVecEnv``; fps = environment steps / wall-clock seconds of
``learn()``, training included. Runs alternate (A2C, REINFORCE, A2C, ...) so that machine noise hits both alike.
"""

import argparse
import json
import time

import torch as th
from stable_baselines3 import A2C
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import REINFORCE


def measure(algo: str, n_envs: int, timesteps: int, seed: int, baseline: str) -> float:
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=seed)
    policy_kwargs = dict(net_arch=[64, 64])
    if algo == "a2c":
        model = A2C("MlpPolicy", env, seed=seed, policy_kwargs=policy_kwargs, device="cpu")
    else:
        model = REINFORCE(
            "MlpPolicy", env, seed=seed, n_episodes=n_envs, baseline=baseline, policy_kwargs=policy_kwargs, device="cpu"
        )
    start = time.perf_counter()
    model.learn(timesteps)
    elapsed = time.perf_counter() - start
    return model.num_timesteps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default="value", choices=["none", "mean", "value"])
    parser.add_argument("--num-threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.num_threads)
    results: dict[str, list[float]] = {"a2c": [], "reinforce": []}
    for repeat in range(args.repeats):
        for algo in results:
            results[algo].append(measure(algo, args.n_envs, args.timesteps, seed=repeat, baseline=args.baseline))
            print(f"{algo:9s} repeat {repeat}: {results[algo][-1]:8.0f} fps", flush=True)
    ratios = [r / a for r, a in zip(results["reinforce"], results["a2c"], strict=True)]
    print(
        json.dumps(
            {
                "fps": results,
                "ratio_per_repeat": ratios,
                "ratio_of_medians": sorted(results["reinforce"])[len(ratios) // 2] / sorted(results["a2c"])[len(ratios) // 2],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
