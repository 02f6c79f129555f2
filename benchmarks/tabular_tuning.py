"""
Score hyperparameters of the tabular methods exactly: train with an entry of ``hyperparams/<algo>.yml`` (plus
``--set`` overrides) over several seeds, then evaluate the learned greedy policy *exactly* from the env's ``P``
table: the expected return from the start distribution within the env's time limit (``max_episode_steps``, 1000
steps when the env has none), next to the same number for an optimal policy (from value iteration).

    python benchmarks/tabular_tuning.py --algo qlearning --env FrozenLake-v1 --seeds 0 1 2
    python benchmarks/tabular_tuning.py --algo sarsa --env CliffWalking-v1 --seeds 0 1 2 --set learning_rate=0.2

This is how the entries of ``hyperparams/qlearning.yml``, ``sarsa.yml`` and ``expected_sarsa.yml`` were chosen
(the comment above each entry gives the command's result). No sampled evaluation episodes: the score has no noise
other than the training seeds'.
"""

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from rl_zoo3.utils import linear_schedule
from stable_baselines3.common.env_util import make_vec_env

from sb3_course.launcher import registry
from sb3_course.launcher.zoo import default_conf_file
from sb3_course.planning import TabularMDP, value_iteration

# keys of a zoo entry that are not constructor arguments
ZOO_KEYS = ("n_timesteps", "n_envs", "policy")


def entry(algo: str, env_id: str, overrides: list[str]) -> dict[str, Any]:
    """The yml entry of ``env_id`` (or ``default``), with ``KEY=VALUE`` overrides (values parsed as YAML)."""
    entries = yaml.safe_load(default_conf_file(algo).read_text())
    hyperparams = dict(entries.get(env_id, entries["default"]))
    for override in overrides:
        key, value = override.split("=", 1)
        hyperparams[key] = yaml.safe_load(value)
    return hyperparams


def constructor_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any]:
    kwargs = {key: value for key, value in hyperparams.items() if key not in ZOO_KEYS}
    if isinstance(kwargs.get("learning_rate"), str):
        kwargs["learning_rate"] = linear_schedule(kwargs["learning_rate"].removeprefix("lin_"))
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])  # as the zoo does
    return kwargs


def horizon_return(mdp: TabularMDP, policy: np.ndarray, horizon: int) -> float:
    """Exact expected undiscounted return of a deterministic policy from ``mu_0`` within ``horizon`` steps."""
    states = np.arange(mdp.n_states)
    transitions, rewards = mdp.transitions[states, policy], mdp.rewards[states, policy]
    value = np.zeros(mdp.n_states)
    for _ in range(horizon):
        value = rewards + transitions @ value
    return float(mdp.initial_distribution @ value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", required=True, choices=["qlearning", "sarsa", "expected_sarsa"])
    parser.add_argument("--env", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--set", nargs="*", default=[], help="KEY=VALUE overrides of the yml entry")
    args = parser.parse_args()

    hyperparams = entry(args.algo, args.env, args.set)
    spec = gym.spec(args.env)
    horizon = spec.max_episode_steps or 1000
    mdp = TabularMDP.from_env(args.env)
    # reference: the optimal policy of the (almost) undiscounted MDP
    optimum = horizon_return(mdp, value_iteration(mdp, gamma=0.9999).policy, horizon)
    found = registry.algorithm(args.algo)
    assert found is not None and found.algorithm_class is not None, f"{args.algo} is not a plugin's algorithm"
    algo_class = found.algorithm_class
    scores, walls = [], []
    for seed in args.seeds:
        env = make_vec_env(args.env, n_envs=int(hyperparams.get("n_envs", 1)), seed=seed)
        model = algo_class(hyperparams.get("policy", "TabularPolicy"), env, seed=seed, **constructor_kwargs(hyperparams))
        start = time.perf_counter()
        model.learn(int(float(hyperparams["n_timesteps"])))
        walls.append(time.perf_counter() - start)
        greedy = model.q_values(np.arange(mdp.n_states)).argmax(axis=1)
        scores.append(horizon_return(mdp, greedy, horizon))
        print(f"seed {seed}: exact return of the greedy policy {scores[-1]:.4f} (optimal {optimum:.4f})", flush=True)
    print(
        json.dumps(
            {
                "algo": args.algo,
                "env": args.env,
                "hyperparams": hyperparams,
                "horizon": horizon,
                "optimal_return": optimum,
                "greedy_returns": scores,
                "mean": float(np.mean(scores)),
                "wall_s": walls,
            }
        )
    )


if __name__ == "__main__":
    main()
