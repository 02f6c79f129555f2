"""
Throughput of the tabular methods against their env: QLearning / SARSA / ExpectedSARSA training on FrozenLake-v1
with 8 envs, and the same ``DummyVecEnv`` (``make_vec_env``, Monitor included) driven by random actions, measured
in the same run.

    python benchmarks/tabular_throughput.py --timesteps 200000 --repeats 5

The random-action baseline draws all its actions before the clock starts: it measures ``env.step`` alone, the
upper bound of any algorithm on this env. steps/s = environment steps / wall-clock seconds of ``learn()`` (what SB3
logs as ``time/fps``). The runs alternate random, qlearning, sarsa, expected_sarsa, random, ... so that machine noise
hits all alike; the ratio (algorithm / random) is taken per repeat (against the random run of the same repeat) and
of the medians, for wall-clock time and for the CPU time of the process (less sensitive to other jobs on a shared
machine). The issue's target: ratio >= 0.8 (the algorithm's own overhead at most a quarter of the env's time).
"""

import argparse
import json
import time
from typing import Any

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import SARSA, ExpectedSARSA, QLearning

ENV_ID = "FrozenLake-v1"
N_ENVS = 8
ALGOS = {"qlearning": QLearning, "sarsa": SARSA, "expected_sarsa": ExpectedSARSA}


def measure_random(timesteps: int, seed: int) -> tuple[float, float]:
    """:return: steps per second of wall-clock time and of CPU time of this process"""
    env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed)
    env.reset()
    n_steps = timesteps // N_ENVS
    actions = np.random.default_rng(seed).integers(int(env.action_space.n), size=(n_steps, N_ENVS))  # type: ignore[attr-defined]
    wall, cpu = time.perf_counter(), time.process_time()
    for step in range(n_steps):
        env.step(actions[step])
    return n_steps * N_ENVS / (time.perf_counter() - wall), n_steps * N_ENVS / (time.process_time() - cpu)


def measure_algo(algo: str, timesteps: int, seed: int) -> tuple[float, float]:
    """:return: steps per second of wall-clock time and of CPU time of this process"""
    env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed)
    model = ALGOS[algo]("TabularPolicy", env, learning_rate=0.1, gamma=0.95, exploration_fraction=0.5, seed=seed)
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - wall), model.num_timesteps / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    args = parser.parse_args()
    names = ["random", *args.algos]
    fps: dict[str, list[float]] = {name: [] for name in names}
    cpu_fps: dict[str, list[float]] = {name: [] for name in names}
    for repeat in range(args.repeats):
        for name in names:
            if name == "random":
                wall, cpu = measure_random(args.timesteps, seed=repeat)
            else:
                wall, cpu = measure_algo(name, args.timesteps, seed=repeat)
            fps[name].append(wall)
            cpu_fps[name].append(cpu)
            print(f"{name:15s} repeat {repeat}: {wall:8.0f} steps/s (wall clock), {cpu:8.0f} steps/s (CPU time)", flush=True)
    summary: dict[str, Any] = {"fps": fps, "cpu_fps": cpu_fps}
    for label, values in (("wall", fps), ("cpu", cpu_fps)):
        median = {name: float(np.median(runs)) for name, runs in values.items()}
        summary[f"median_{label}"] = median
        summary[f"ratio_per_repeat_{label}"] = {
            algo: [a / r for a, r in zip(values[algo], values["random"], strict=True)] for algo in args.algos
        }
        summary[f"ratio_of_medians_{label}"] = {algo: median[algo] / median["random"] for algo in args.algos}
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
