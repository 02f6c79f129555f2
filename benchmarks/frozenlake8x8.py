"""
The tabular methods on an env nobody tuned them for: deterministic FrozenLake8x8-v1 (``is_slippery=False``),
gamma 0.9, the class defaults otherwise (one env, as ``gym.make`` gives), then with more exploration.

    python benchmarks/frozenlake8x8.py --seeds 0 1 2 3 4
    python benchmarks/frozenlake8x8.py --algos qlearning --seeds 0 1 2 3 4 --timesteps 1000000 \
        --set exploration_fraction=0.5 exploration_final_eps=0.5

Each run is scored exactly from the env's ``P`` table (``sb3_course.planning``), no evaluation episodes:

- ``V(0)``: the value from the start state of the greedy policy (``predict(deterministic=True)``), against
  ``V*(0) = 0.9**13 = 0.254`` (the goal is 14 steps away);
- ``Q*``: how many of the 53 states where the agent acts (holes and goal excluded) have
  ``max_a |Q(s, a) - Q*(s, a)| <= --tol``, and the largest error;
- ``q_pi`` (SARSA, Expected SARSA): the same count against ``q_pi`` of the method's own final epsilon-greedy policy
  (greedy ties split, as the methods act), which is what an on-policy method learns with epsilon > 0, not ``Q*``.

With ``--misses``, each run also lists the states outside the tolerance: ``|Q(s, .) - Q*(s, .)|`` and how many times
each action was taken there.
"""

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.planning import TabularMDP, epsilon_greedy_policy, policy_evaluation, value_iteration
from sb3_course.planning.dynamic_programming import q_from_v
from sb3_course.tabular.td import TabularAlgorithm

ENV_ID, ENV_KWARGS, GAMMA = "FrozenLake8x8-v1", dict(is_slippery=False), 0.9
ALGOS: dict[str, type[TabularAlgorithm]] = {"qlearning": QLearning, "sarsa": SARSA, "expected_sarsa": ExpectedSARSA}


class CountVisits(BaseCallback):
    """Counts the steps taken in each ``(s, a)``."""

    def __init__(self, n_states: int, n_actions: int):
        super().__init__()
        self.visits = np.zeros((n_states, n_actions), dtype=np.int64)

    def _on_step(self) -> bool:
        np.add.at(self.visits, (self.locals["states"], self.locals["actions"]), 1)
        return True


def misses(model: TabularAlgorithm, mdp: TabularMDP, q_star: np.ndarray, tol: float, visits: np.ndarray) -> list[str]:
    """:return: a line per state where the agent acts outside the tolerance: its errors and visits per action"""
    error = np.abs(model.q_values(np.arange(mdp.n_states)) - q_star)
    outside = np.flatnonzero(mdp.reachable_states() & (error.max(axis=1) > tol))
    return [f"  state {s}: |Q - Q*| {np.round(error[s], 3).tolist()}, visits {visits[s].tolist()}" for s in outside]


def score(model: TabularAlgorithm, mdp: TabularMDP, q_star: np.ndarray, tol: float) -> dict[str, Any]:
    acting = mdp.reachable_states()
    q = model.q_values(np.arange(mdp.n_states))
    greedy, _ = model.predict(np.arange(mdp.n_states), deterministic=True)
    error = np.abs(q - q_star).max(axis=1)[acting]
    result = {
        "v0": float(policy_evaluation(mdp, greedy, GAMMA)[0]),
        "n_q_star": int((error <= tol).sum()),
        "max_error": float(error.max()),
    }
    if not isinstance(model, QLearning):
        q_pi = q_from_v(mdp, policy_evaluation(mdp, epsilon_greedy_policy(q, model.exploration_rate), GAMMA), GAMMA)
        result["n_q_pi"] = int((np.abs(q - q_pi).max(axis=1)[acting] <= tol).sum())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--timesteps", type=int, default=300_000)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--tol", type=float, default=0.05, help="the tolerance of max_a |Q(s, a) - Q*(s, a)|")
    parser.add_argument("--set", nargs="*", default=[], help="KEY=VALUE constructor arguments (values parsed as YAML)")
    parser.add_argument("--misses", action="store_true", help="list the states outside the tolerance, with visits")
    args = parser.parse_args()

    kwargs: dict[str, Any] = dict(gamma=GAMMA)
    for override in args.set:
        key, value = override.split("=", 1)
        kwargs[key] = yaml.safe_load(value)
    mdp = TabularMDP.from_env(gym.make(ENV_ID, **ENV_KWARGS))
    optimum = value_iteration(mdp, gamma=GAMMA)
    n_acting = int(mdp.reachable_states().sum())
    print(f"V*(0) = {optimum.v[0]:.4f}; {n_acting} states where the agent acts; {kwargs}, {args.timesteps} steps", flush=True)
    summary: dict[str, Any] = {"kwargs": kwargs, "timesteps": args.timesteps, "n_envs": args.n_envs, "v_star0": optimum.v[0]}
    for name in args.algos:
        runs = []
        for seed in args.seeds:
            env = make_vec_env(ENV_ID, n_envs=args.n_envs, seed=seed, env_kwargs=ENV_KWARGS)
            model = ALGOS[name]("TabularPolicy", env, seed=seed, **kwargs)
            counter = CountVisits(mdp.n_states, mdp.n_actions)
            start = time.perf_counter()
            model.learn(args.timesteps, callback=counter if args.misses else None)
            runs.append({"seed": seed, **score(model, mdp, optimum.q, args.tol), "wall_s": time.perf_counter() - start})
            print(f"{name} seed {seed}: " + ", ".join(f"{k} {v:.4g}" for k, v in runs[-1].items() if k != "seed"), flush=True)
            if args.misses:
                print("\n".join(misses(model, mdp, optimum.q, args.tol, counter.visits)), flush=True)
        summary[name] = runs
        line = " / ".join(f"{run['v0']:.3f}" for run in runs)
        counts = " / ".join(str(run["n_q_star"]) for run in runs)
        on_policy = "" if name == "qlearning" else ", q_pi " + " / ".join(str(run["n_q_pi"]) for run in runs)
        print(f"{name}: V(0) {line}; states within {args.tol} of Q* (of {n_acting}) {counts}{on_policy}", flush=True)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
