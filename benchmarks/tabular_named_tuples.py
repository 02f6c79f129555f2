"""
What naming the planned steps of ``sb3_course.tabular.plan`` would cost: the shipped plan yields plain tuples; the
``named`` variant here yields ``typing.NamedTuple`` s (``RandomOrder``, ``Exploration``, ``PlannedStep``, built per
step with ``_make``, their cheapest constructor), the same draws otherwise.

    python benchmarks/tabular_named_tuples.py --repeats 3
    python benchmarks/tabular_named_tuples.py --overhead --repeats 3 --timesteps 80000 --chunk 2000
    python benchmarks/tabular_named_tuples.py --micro

In each repeat and for each method, two models with the same seed learn on FrozenLake-v1 (8 envs, ``make_vec_env``)
in alternating chunks of ``--chunk`` steps, one with each plan (patched into ``sb3_course.tabular.td``), their order
flipping at every chunk; each rate is the steps over the total time of its chunks (training steps/s). The two models
share numpy's global generator, so their draws differ: timing only. ``--overhead`` learns from
``tabular_throughput.ReplayVecEnv`` instead (the algorithm alone, plus a replayed step that costs next to nothing):
microseconds per step of the 8 envs, 10th percentile of the chunks. ``--micro`` times drawing and iterating plans of
``PLAN_STEPS`` steps alone, with the unpacking a step does.
"""

import argparse
import functools
import time
import timeit
from collections.abc import Callable, Iterator
from itertools import repeat
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

import sb3_course.tabular.plan as shipped
import sb3_course.tabular.td as td
from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.tabular.plan import MAX_PLANNED_DRAWS, PLAN_STEPS, uniform_actions

ALGOS: dict[str, Callable[..., td.TabularAlgorithm]] = {
    "qlearning": QLearning,
    "sarsa": SARSA,
    "expected_sarsa": ExpectedSARSA,
}
N_ENVS = 8


class RandomOrder(NamedTuple):
    flat: np.ndarray
    actions: np.ndarray
    row_starts: np.ndarray


class Exploration(NamedTuple):
    explore: np.ndarray
    random_actions: np.ndarray
    order: RandomOrder


class PlannedStep(NamedTuple):
    progress_remaining: float
    epsilon: float
    alpha: float
    exploration: Exploration


def named_exploration_draws(uniform: np.ndarray, epsilon: float | np.ndarray, n_actions: int) -> Iterator[Exploration]:
    """``plan.exploration_draws`` yielding named tuples"""
    n_steps, batch = uniform.shape[:2]
    orders = uniform[..., 2:].argsort(axis=-1)
    row_starts = n_actions * np.arange(batch)
    random_orders = map(RandomOrder._make, zip(orders + row_starts[:, None], orders.reshape(n_steps, -1), repeat(row_starts)))
    explore, random_actions = uniform[..., 0] < epsilon, uniform_actions(uniform[..., 1], n_actions)
    return map(Exploration._make, zip(explore, random_actions, random_orders, strict=True))


def named_plan_steps(model: Any, n_steps: int) -> Iterator[PlannedStep]:
    """``plan.plan_steps`` yielding named tuples"""
    n_envs, n_actions = model.n_envs, model._n_actions
    while n_steps > 1 and n_steps * n_envs * (n_actions + 2) > MAX_PLANNED_DRAWS:
        n_steps //= 2
    starts = model.num_timesteps + n_envs * np.arange(n_steps)
    progress_remaining: list[float] = (1.0 - starts / model._total_timesteps).tolist()
    epsilons = [float(model.exploration_schedule(p)) for p in progress_remaining]
    alphas = [float(model.lr_schedule(p)) for p in progress_remaining]
    uniform = np.random.random((n_steps, n_envs, n_actions + 2))
    exploration = named_exploration_draws(uniform, np.array(epsilons)[:, None], n_actions)
    return map(PlannedStep._make, zip(progress_remaining, epsilons, alphas, exploration, strict=True))


VARIANTS = {
    "tuples": (shipped.plan_steps, shipped.exploration_draws),
    "named": (named_plan_steps, named_exploration_draws),
}


def use(variant: str) -> None:
    td.plan_steps, td.exploration_draws = VARIANTS[variant]


def learn(repeats: int, timesteps: int, chunk: int, overhead: bool) -> None:
    if overhead:
        from tabular_throughput import ReplayVecEnv
    results: dict[str, dict[str, list[float]]] = {name: {v: [] for v in VARIANTS} for name in ALGOS}
    for seed in range(repeats):
        for name, algo in ALGOS.items():
            models, seconds, chunks = {}, dict.fromkeys(VARIANTS, 0.0), {v: [] for v in VARIANTS}  # type: ignore[var-annotated]
            for v in VARIANTS:
                env = ReplayVecEnv(4096, seed=seed) if overhead else make_vec_env("FrozenLake-v1", n_envs=N_ENVS, seed=seed)
                models[v] = algo("TabularPolicy", env, learning_rate=0.1, gamma=0.95, exploration_fraction=0.5, seed=seed)
            for k in range(timesteps // chunk):
                for v in list(VARIANTS) if k % 2 else list(VARIANTS)[::-1]:
                    use(v)
                    start = time.perf_counter()
                    models[v].learn(chunk, reset_num_timesteps=models[v].num_timesteps == 0)
                    chunks[v].append(time.perf_counter() - start)
                    seconds[v] += chunks[v][-1]
            for v in VARIANTS:
                if overhead:
                    results[name][v].append(float(np.percentile(chunks[v], 10)) * 1e6 / (chunk / N_ENVS))
                else:
                    results[name][v].append(models[v].num_timesteps / seconds[v])
        unit = "us per step" if overhead else "steps/s"
        line = ", ".join(
            f"{n} {r['tuples'][-1]:.1f} / {r['named'][-1]:.1f} ({r['named'][-1] / r['tuples'][-1] - 1:+.1%})"
            for n, r in results.items()
        )
        print(f"repeat {seed}, {unit}, tuples / named: {line}", flush=True)
    use("tuples")


def micro(n_plans: int = 2000, repeats: int = 7) -> None:
    model = SimpleNamespace(
        n_envs=N_ENVS,
        _n_actions=4,
        num_timesteps=0,
        _total_timesteps=10**6,
        exploration_schedule=lambda _: 0.1,
        lr_schedule=lambda _: 0.1,
    )

    def run(plan_steps: Callable[..., Iterator[Any]]) -> None:
        for _ in range(n_plans):
            for _progress, _epsilon, _alpha, exploration in plan_steps(model, PLAN_STEPS):
                _explore, _random_actions, (_flat, _actions, _row_starts) = exploration

    times: dict[str, list[float]] = {v: [] for v in VARIANTS}
    for _ in range(repeats):
        for v, (plan_steps, _) in VARIANTS.items():
            seconds = timeit.timeit(functools.partial(run, plan_steps), number=1)
            times[v].append(seconds * 1e6 / (n_plans * PLAN_STEPS))
    print(
        f"us per planned step, min / median of {repeats}: "
        + ", ".join(f"{v} {min(t):.2f} / {np.median(t):.2f}" for v, t in times.items())
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timesteps", type=int, default=192_000, help="steps per method, variant and repeat")
    parser.add_argument("--chunk", type=int, default=8_000)
    parser.add_argument("--overhead", action="store_true", help="the algorithm alone, on a replayed stream of the env")
    parser.add_argument("--micro", action="store_true", help="the plans alone")
    args = parser.parse_args()
    if args.micro:
        micro()
    else:
        learn(args.repeats, args.timesteps, args.chunk, args.overhead)


if __name__ == "__main__":
    main()
