"""
The figures behind the tabular tests of tests/test_ground_truth.py, over more seeds: the same settings, scored
exactly from the env's ``P`` table (``sb3_course.planning``).

    python benchmarks/tabular_ground_truth.py --seeds 0 1 2 3 4

- Q-learning, FrozenLake-v1 4x4, gamma 0.9, 8 envs, uniformly random behaviour: deterministic (alpha 0.5, 20k
  steps) max |Q - Q*|; slippery (alpha linear from 0.05 to 0, 200k steps) max / mean over the states where the agent
  acts;
- CliffWalking-v1 (Sutton & Barto's example 6.6), epsilon 0.1 constant, alpha 0.1, undiscounted, 8 envs, 50k steps:
  each method's greedy return from the start, whether its greedy path enters the row next to the cliff between start
  and goal, and the exact value of its epsilon-greedy behaviour policy (the best epsilon-greedy policy's: -20.708).
"""

import argparse
import json
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import LinearSchedule

from sb3_course import SARSA, ExpectedSARSA, QLearning
from sb3_course.planning import TabularMDP, epsilon_greedy_policy, policy_evaluation, value_iteration
from sb3_course.tabular.td import TabularAlgorithm

CLIFF_START, CLIFF_EPSILON = 36, 0.1


def frozen_lake(seed: int, slippery: bool) -> dict[str, float]:
    mdp = TabularMDP.from_env(gym.make("FrozenLake-v1", is_slippery=slippery))
    q_star = value_iteration(mdp, gamma=0.9).q
    env = make_vec_env("FrozenLake-v1", n_envs=8, seed=seed, env_kwargs=dict(is_slippery=slippery))
    alpha: Any = LinearSchedule(0.05, 0.0, 1.0) if slippery else 0.5
    model = QLearning(
        "TabularPolicy", env, learning_rate=alpha, gamma=0.9, exploration_initial_eps=1.0, exploration_final_eps=1.0, seed=seed
    )
    model.learn(200_000 if slippery else 20_000)
    error = np.abs(model.q_values(np.arange(16)) - q_star)[mdp.reachable_states()]
    return {"max": float(error.max()), "mean": float(error.mean())}


def greedy_path(model: TabularAlgorithm) -> tuple[list[int], float]:
    env = gym.make("CliffWalking-v1")
    state, _ = env.reset(seed=0)
    path, episode_return = [state], 0.0
    for _ in range(100):
        state, reward, terminated, _, _ = env.step(int(model.predict(state, deterministic=True)[0]))
        path.append(state)
        episode_return += float(reward)
        if terminated:
            break
    return path, episode_return


def cliff(seed: int) -> dict[str, dict[str, Any]]:
    mdp = TabularMDP.from_env("CliffWalking-v1")
    result = {}
    for algo in (QLearning, SARSA, ExpectedSARSA):
        env = make_vec_env("CliffWalking-v1", n_envs=8, seed=seed)
        model = algo(
            "TabularPolicy",
            env,
            learning_rate=0.1,
            gamma=1.0,
            exploration_initial_eps=CLIFF_EPSILON,
            exploration_final_eps=CLIFF_EPSILON,
            seed=seed,
        ).learn(50_000)
        path, greedy_return = greedy_path(model)
        behaviour = epsilon_greedy_policy(model.q_values(np.arange(48)), CLIFF_EPSILON)
        result[algo.__name__] = {
            "greedy_return": greedy_return,
            "edge_row": any(state // 12 == 2 for state in path if 1 <= state % 12 <= 10),
            "behaviour_value": float(policy_evaluation(mdp, behaviour, 1.0)[CLIFF_START]),
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    summary: dict[str, Any] = {}
    for seed in args.seeds:
        summary[seed] = {
            "deterministic": frozen_lake(seed, slippery=False),
            "slippery": frozen_lake(seed, slippery=True),
            "cliff": cliff(seed),
        }
        print(json.dumps({seed: summary[seed]}), flush=True)


if __name__ == "__main__":
    main()
