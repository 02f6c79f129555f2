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

    python benchmarks/tabular_throughput.py --overhead --timesteps 8000 --repeats 41

times the algorithm alone instead: each method learns from a ``ReplayVecEnv`` that replays a recorded stream of the
same env at almost no cost; the microseconds per step (``n_envs`` transitions), the replay's own step subtracted, are
the 10th percentile of the repeats (the fastest runs are the least disturbed). Fine enough to see one numpy call.

    python benchmarks/tabular_throughput.py --overhead --tie-break --timesteps 8000 --repeats 41

adds, in the same process, other greedy choices of the epsilon-greedy step: ``first_best`` (``argmax``, ties broken
by index, as before issue 11), and two other ways to break the ties at random: ``kth_best`` (one draw per env picks
the k-th maximiser via a cumsum) and ``largest_key`` (one key per action, the maximiser with the largest key), against
the shipped one (the first best action in a random order of the actions, planned with the other draws).
"""

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.common.exploration import epsilon_greedy
from sb3_course.tabular.td import TabularAlgorithm

ENV_ID = "FrozenLake-v1"
N_ENVS = 8
ALGOS: dict[str, Callable[..., TabularAlgorithm]] = {"qlearning": QLearning, "sarsa": SARSA, "expected_sarsa": ExpectedSARSA}


def first_best(self: TabularAlgorithm, states: np.ndarray) -> np.ndarray:
    """The greedy choice before issue 11: the first best action"""
    explore, random_actions, _ = self._step_exploration
    return epsilon_greedy(self._q[states].argmax(axis=1), explore, random_actions)


# (timing only: the same draws at every step for the two alternatives below)
DRAWS = np.random.default_rng(0).random((N_ENVS, 4))


def kth_best(self: TabularAlgorithm, states: np.ndarray) -> np.ndarray:
    """Ties broken at random by one draw per env: the k-th maximiser, k = floor(u * number of maximisers)"""
    explore, random_actions, _ = self._step_exploration
    q = self._q[states]
    best = q == q.max(axis=1, keepdims=True)
    k = DRAWS[:, 0] * best.sum(axis=1)
    return epsilon_greedy((best.cumsum(axis=1) > k[:, None]).argmax(axis=1), explore, random_actions)


def largest_key(self: TabularAlgorithm, states: np.ndarray) -> np.ndarray:
    """Ties broken at random by one key per action: the maximiser with the largest key"""
    explore, random_actions, _ = self._step_exploration
    q = self._q[states]
    return epsilon_greedy((DRAWS * (q == q.max(axis=1, keepdims=True))).argmax(axis=1), explore, random_actions)


# the other greedy choices timed by --tie-break, as subclasses of each method
TIE_BREAKS = {"first_best": first_best, "kth_best": kth_best, "largest_key": largest_key}
VARIANTS: dict[str, Callable[..., TabularAlgorithm]] = {
    f"{name}/{tie_break}": type(f"{algo.__name__}_{tie_break}", (algo,), {"_step_epsilon_greedy": method})  # type: ignore[misc]
    for name, algo in ALGOS.items()
    for tie_break, method in TIE_BREAKS.items()
}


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


class ReplayVecEnv(VecEnv):
    """
    The steps of ``make_vec_env(ENV_ID, n_envs=N_ENVS)`` driven by random actions, recorded once (observations,
    rewards, episode ends, the Monitor's infos) and replayed whatever the actions: a step costs next to nothing.
    """

    def __init__(self, n_steps: int, seed: int):
        env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed)
        super().__init__(N_ENVS, env.observation_space, env.action_space)
        self.first_obs = np.asarray(env.reset())
        rng = np.random.default_rng(seed)
        self.stream = [env.step(rng.integers(4, size=N_ENVS)) for _ in range(n_steps)]
        self.index = 0

    def reset(self) -> Any:
        self.index = 0
        return np.copy(self.first_obs)

    def step_async(self, actions: np.ndarray) -> None:
        pass

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.stream[self.index % len(self.stream)]
        self.index += 1
        # (a new observation array at every step, as a DummyVecEnv gives)
        return np.array(obs), rewards, dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [None] * self.num_envs

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        pass

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def overhead(names: list[str], timesteps: int, repeats: int) -> dict[str, float]:
    """:return: microseconds of the algorithm alone per step of the ``N_ENVS`` envs (10th percentile of the repeats)"""
    env, vec_steps = ReplayVecEnv(4096, seed=0), timesteps // N_ENVS
    actions = np.zeros(N_ENVS, dtype=np.int64)
    seconds: dict[str, list[float]] = {name: [] for name in ["replay", *names]}
    for repeat in range(repeats):
        start = time.perf_counter()
        for _ in range(vec_steps):
            env.step(actions)
        seconds["replay"].append(time.perf_counter() - start)
        for name in names if repeat % 2 else names[::-1]:
            model = {**ALGOS, **VARIANTS}[name](
                "TabularPolicy", env, learning_rate=0.1, gamma=0.95, exploration_fraction=0.5, seed=0
            )
            seconds[name].append(learn_chunk(model, vec_steps * N_ENVS))
    us = {name: float(np.percentile(values, 10)) * 1e6 / vec_steps for name, values in seconds.items()}
    return {"replay_step_us": us["replay"], **{name: us[name] - us["replay"] for name in names}}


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
    parser.add_argument("--overhead", action="store_true", help="time the algorithm alone, on a replayed stream")
    parser.add_argument("--tie-break", action="store_true", help="with --overhead: also the other greedy choices")
    args = parser.parse_args()
    if args.overhead:
        names = [f"{name}/{tie_break}" for name in args.algos for tie_break in TIE_BREAKS] if args.tie_break else []
        print(json.dumps({"us_per_step": overhead([*args.algos, *names], args.timesteps, args.repeats)}, indent=1))
        return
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
