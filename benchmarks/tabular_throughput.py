"""
Throughput of the tabular methods against their env: QLearning / SARSA / ExpectedSARSA training on FrozenLake-v1
with 8 envs, and the same ``DummyVecEnv`` (``make_vec_env``, Monitor included) driven by random actions, measured
in the same run.

    python benchmarks/tabular_throughput.py --timesteps 200000 --chunk 16000 --repeats 3

The random-action baseline draws its actions before the clock starts: it measures ``env.step`` alone, the upper
bound of any algorithm on this env. On a shared machine the speed of everything drifts by tens of percent within
seconds, so the measurement interleaves finely: each repeat alternates chunks of ``--chunk`` steps, random, qlearning,
sarsa, expected_sarsa, random, ... (the models go on learning across chunks with ``reset_num_timesteps=False``), and
each rate is the total steps over the total time of its chunks. Two ratios per algorithm:

- ``ratio``: training steps/s over random-action steps/s (the issue's target: >= 0.8);
- ``env_share``: inside the training run itself, the time spent in ``env.step`` over the time of ``learn()``: the
  same ratio measured on the very same steps, which no drift can bias (the algorithm's own overhead is
  ``1 / env_share - 1`` of the env's time; the two clock reads per step count as the algorithm's).
"""

import argparse
import json
import time
from typing import Any

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.tabular.td import TabularAlgorithm

ENV_ID = "FrozenLake-v1"
N_ENVS = 8
ALGOS = {"qlearning": QLearning, "sarsa": SARSA, "expected_sarsa": ExpectedSARSA}


class TimedStep:
    """Wraps ``env.step`` of a ``VecEnv`` and adds up its wall-clock time."""

    def __init__(self, env: VecEnv):
        self.step = env.step
        self.seconds = 0.0

    def __call__(self, actions: np.ndarray) -> Any:
        start = time.perf_counter()
        result = self.step(actions)
        self.seconds += time.perf_counter() - start
        return result


def random_chunk(env: VecEnv, actions: np.ndarray) -> float:
    """:return: seconds to step ``env`` through ``actions`` (n_steps, n_envs)"""
    start = time.perf_counter()
    for step_actions in actions:
        env.step(step_actions)
    return time.perf_counter() - start


def learn_chunk(model: TabularAlgorithm, timesteps: int) -> float:
    """:return: seconds of ``model.learn(timesteps)``, continuing the previous chunks"""
    start = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=model.num_timesteps == 0)
    return time.perf_counter() - start


def run_repeat(names: list[str], timesteps: int, chunk: int, seed: int) -> dict[str, dict[str, float]]:
    n_chunks, vec_steps = max(1, timesteps // chunk), chunk // N_ENVS
    random_env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed)
    random_env.reset()
    rng = np.random.default_rng(seed)
    models, timers = {}, {}
    for name in names:
        env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed)
        timers[name] = TimedStep(env)
        env.step = timers[name]  # type: ignore[method-assign]
        models[name] = ALGOS[name]("TabularPolicy", env, learning_rate=0.1, gamma=0.95, exploration_fraction=0.5, seed=seed)
    seconds = {name: 0.0 for name in ["random", *names]}
    for _ in range(n_chunks):
        seconds["random"] += random_chunk(random_env, rng.integers(4, size=(vec_steps, N_ENVS)))
        for name in names:
            seconds[name] += learn_chunk(models[name], vec_steps * N_ENVS)
    total_steps = n_chunks * vec_steps * N_ENVS
    result = {"random": {"fps": total_steps / seconds["random"]}}
    for name in names:
        fps = models[name].num_timesteps / seconds[name]
        result[name] = {"fps": fps, "ratio": fps / result["random"]["fps"], "env_share": timers[name].seconds / seconds[name]}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=200_000, help="steps per algorithm and repeat")
    parser.add_argument("--chunk", type=int, default=16_000, help="steps of one chunk of the interleaving")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    args = parser.parse_args()
    repeats = []
    for repeat in range(args.repeats):
        repeats.append(run_repeat(args.algos, args.timesteps, args.chunk, seed=repeat))
        line = ", ".join(
            f"{name} {values['fps']:.0f} steps/s"
            + (f" (ratio {values['ratio']:.3f}, env_share {values['env_share']:.3f})" if name != "random" else "")
            for name, values in repeats[-1].items()
        )
        print(f"repeat {repeat}: {line}", flush=True)
    summary: dict[str, Any] = {"repeats": repeats}
    for name in args.algos:
        summary[name] = {
            key: {
                "median": float(np.median([r[name][key] for r in repeats])),
                "min": float(min(r[name][key] for r in repeats)),
            }
            for key in ("ratio", "env_share")
        }
    summary["random_fps_median"] = float(np.median([r["random"]["fps"] for r in repeats]))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
