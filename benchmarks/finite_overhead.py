"""
What the non-finite checks (``sb3_course.common.finite``) cost: REINFORCE and FQI on CartPole-v1, Q-learning on
FrozenLake-v1 (8 envs), each trained with the checks on and off (``finite.ENABLED``), from the same seed.

    OMP_NUM_THREADS=1 python benchmarks/finite_overhead.py --repeats 7

After one warm-up run, not counted, each repeat trains one model with the checks on and one with them off, back to
back, in alternating order (on/off, off/on, ...), so that the drift of a shared machine hits both alike; the overhead
is the ratio of the median ``learn()`` times, on over off (1.03 is 3%). The median of the per-repeat ratios (``pairs``)
and the ratio of the median CPU times of the process (``cpu``: the time other processes of a loaded machine take is
not counted) are printed too. Same seed, same hyperparameters: with finite values both runs take the same steps.

The checks' own cost per step of the ``VecEnv`` is timed apart too (``timeit`` of the per-step checks on arrays of
the run's shapes, best of 5), as a share of the step's time with the checks off: a figure no drift can bias.
"""

import argparse
import json
import math
import statistics
import time
import timeit
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI, REINFORCE, QLearning
from sb3_course.common import finite
from sb3_course.common.transitions import check_last_added

SEED = 0


def reinforce() -> BaseAlgorithm:
    return REINFORCE("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1, seed=SEED), seed=SEED, device="cpu")


def fqi() -> BaseAlgorithm:
    env = make_vec_env("CartPole-v1", n_envs=1, seed=SEED)
    return FQI("MlpPolicy", env, train_freq=500, n_iterations=5, gradient_steps=50, seed=SEED, device="cpu")


def qlearning() -> BaseAlgorithm:
    return QLearning("TabularPolicy", make_vec_env("FrozenLake-v1", n_envs=8, seed=SEED), seed=SEED)


# name -> (env, model factory)
CASES: dict[str, tuple[str, Callable[[], BaseAlgorithm]]] = {
    "reinforce": ("CartPole-v1", reinforce),
    "fqi": ("CartPole-v1", fqi),
    "qlearning": ("FrozenLake-v1 x8", qlearning),
}


def check_cost(name: str, model: BaseAlgorithm) -> float:
    """:return: the microseconds of the checks of one step of ``model``'s ``VecEnv`` (one trained for a while)"""
    n_envs = model.n_envs
    obs = np.zeros((n_envs, *model.observation_space.shape), dtype=np.float32)  # type: ignore[misc]
    rewards, dones, infos = np.ones(n_envs, dtype=np.float32), np.zeros(n_envs, dtype=bool), [{}] * n_envs
    squared = np.float64(1.0)
    step: Callable[[], Any] = {
        "reinforce": lambda: finite.check_step(obs, rewards, dones, infos, 100),
        "fqi": lambda: check_last_added(model.replay_buffer, 100),  # type: ignore[attr-defined]
        # (the tabular step's inline test of the squared TD errors it computes anyway)
        "qlearning": lambda: finite.ENABLED and not math.isfinite(squared),
    }[name]
    return min(timeit.repeat(step, number=10_000, repeat=5)) / 10_000 * 1e6


def timed_learn(make_model: Callable[[], BaseAlgorithm], timesteps: int, checks: bool) -> tuple[float, float, BaseAlgorithm]:
    """:return: the wall-clock and CPU seconds of ``learn(timesteps)`` of a fresh model, the checks on or off"""
    model = make_model()
    finite.ENABLED = checks
    try:
        start, start_cpu = time.perf_counter(), time.process_time()
        model.learn(timesteps)
        return time.perf_counter() - start, time.process_time() - start_cpu, model
    finally:
        finite.ENABLED = True


def measure(name: str, timesteps: int, repeats: int) -> dict[str, Any]:
    env_id, make_model = CASES[name]
    times: dict[bool, list[float]] = {True: [], False: []}
    cpu_times: dict[bool, list[float]] = {True: [], False: []}
    *_, model = timed_learn(make_model, timesteps, True)  # warm-up (torch's first calls), not counted
    for repeat in range(repeats):
        for checks in (True, False) if repeat % 2 == 0 else (False, True):
            seconds, cpu_seconds, _ = timed_learn(make_model, timesteps, checks)
            times[checks].append(seconds)
            cpu_times[checks].append(cpu_seconds)
    on, off = statistics.median(times[True]), statistics.median(times[False])
    cpu_ratio = statistics.median(cpu_times[True]) / statistics.median(cpu_times[False])
    pair_ratios = [a / b for a, b in zip(times[True], times[False], strict=True)]
    step_us = off / (timesteps / model.n_envs) * 1e6
    check_us = check_cost(name, model)
    return dict(
        algo=name,
        env=env_id,
        timesteps=timesteps,
        repeats=repeats,
        median_on_s=round(on, 4),
        median_off_s=round(off, 4),
        ratio_of_medians=round(on / off, 4),
        median_pair_ratio=round(statistics.median(pair_ratios), 4),
        cpu_ratio_of_medians=round(cpu_ratio, 4),
        step_off_us=round(step_us, 2),
        check_us=round(check_us, 3),
        check_share=round(check_us / step_us, 5),
        on_s=[round(t, 4) for t in times[True]],
        off_s=[round(t, 4) for t in times[False]],
        on_cpu_s=[round(t, 4) for t in cpu_times[True]],
        off_cpu_s=[round(t, 4) for t in cpu_times[False]],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7, help="pairs of runs (on, off) per algorithm")
    parser.add_argument("--reinforce-steps", type=int, default=5000)
    parser.add_argument("--fqi-steps", type=int, default=2000)
    parser.add_argument("--qlearning-steps", type=int, default=200_000)
    parser.add_argument("--algos", nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    steps = {"reinforce": args.reinforce_steps, "fqi": args.fqi_steps, "qlearning": args.qlearning_steps}
    print(f"{'algo':10s} {'env':17s} {'steps':>7s} {'on (s)':>7s} {'off (s)':>7s} {'on/off':>7s} {'pairs':>7s} {'cpu':>7s} "
          f"{'step us':>8s} {'check us':>8s} {'share':>6s}")  # fmt: skip
    for name in args.algos:
        result = measure(name, steps[name], args.repeats)
        columns = ["median_on_s", "median_off_s", "ratio_of_medians", "median_pair_ratio", "cpu_ratio_of_medians"]
        figures = " ".join(f"{result[key]:7.3f}" for key in columns)
        print(f"{name:10s} {result['env']:17s} {result['timesteps']:7d} {figures} {result['step_off_us']:8.1f} "
              f"{result['check_us']:8.2f} {result['check_share']:6.2%}", flush=True)  # fmt: skip
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
