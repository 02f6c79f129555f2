"""
Fitted Q Evaluation as offline policy selection on CartPole-v1: do FQE estimates rank a run's checkpoints as their
true discounted returns do?

    python benchmarks/fqe_cartpole.py --seed 0 --checkpoints 2048 6144 12288 20480 61440 --num-threads 1

Trains one PPO run (SB3's defaults, seed ``--seed``; ``n_steps=2048``, so checkpoints at multiples of 2048),
copied at each of ``--checkpoints`` timesteps, from a weak one to a solved one; records a dataset with a different
policy (a second PPO run, seed ``--seed + 1``, its ``--behaviour-checkpoints`` sampled stochastically, plus uniform
random actions); fits FQE for each checkpoint of the first run from that dataset; and measures each checkpoint's
true discounted return by running the same (stochastic) policy for ``--eval-episodes`` episodes. Prints, as JSON,
the estimates, the returns, Spearman's rank correlation and the relative error of the best checkpoint's estimate.
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch as th
from scipy import stats
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_course.offline.evaluate import discounted_returns
from sb3_course.offline.fqe import FQE


def checkpoints(seed: int, steps: list[int]) -> list[PPO]:
    """One PPO run, copied at each of ``steps`` timesteps."""
    model = PPO("MlpPolicy", "CartPole-v1", seed=seed, device="cpu")
    saved, done = [], 0
    for step in steps:
        model.learn(step - done, reset_num_timesteps=False)
        done = step
        copy = PPO("MlpPolicy", "CartPole-v1", seed=seed, device="cpu")
        copy.policy.load_state_dict(model.policy.state_dict())
        saved.append(copy)
    return saved


def record(models: list[PPO], n_per_model: int, n_random: int, seed: int) -> ReplayBuffer:
    """Transitions of each model (stochastic actions) and of uniform random actions, in one replay buffer."""
    env = gym.make("CartPole-v1")
    buffer = ReplayBuffer(len(models) * n_per_model + n_random, env.observation_space, env.action_space, device="cpu")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for policy, n in [*[(model, n_per_model) for model in models], (None, n_random)]:
        for _ in range(n):
            action = env.action_space.sample() if policy is None else int(policy.predict(obs, deterministic=False)[0])
            next_obs, reward, terminated, truncated, _ = env.step(action)
            buffer.add(obs, next_obs, np.array([action]), np.array([reward]), np.array([terminated or truncated]),
                       [{"TimeLimit.truncated": truncated and not terminated}])  # fmt: skip
            obs = next_obs
            if terminated or truncated:
                obs, _ = env.reset(seed=int(rng.integers(2**31)))
    return buffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[2048, 6144, 12288, 20480, 61440])
    parser.add_argument("--behaviour-checkpoints", type=int, nargs="+", default=[10_000, 30_000, 60_000])
    parser.add_argument("--n-per-model", type=int, default=10_000)
    parser.add_argument("--n-random", type=int, default=5_000)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--n-iterations", type=int, default=500)
    parser.add_argument("--gradient-steps", type=int, default=50)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--num-threads", type=int, default=2)
    args = parser.parse_args()
    th.set_num_threads(args.num_threads)
    start = time.time()
    evaluated = checkpoints(args.seed, args.checkpoints)
    buffer = record(checkpoints(args.seed + 1, args.behaviour_checkpoints), args.n_per_model, args.n_random, args.seed)
    estimates, returns = [], []
    for model in evaluated:
        fqe = FQE(model, buffer, gamma=args.gamma, n_iterations=args.n_iterations, gradient_steps=args.gradient_steps,
                  net_arch=args.net_arch, seed=args.seed, device="cpu")  # fmt: skip
        estimates.append(fqe.fit())
        returns.append(discounted_returns(fqe, "CartPole-v1", args.eval_episodes, args.gamma, seed=1000 + args.seed))
        print(f"FQE {estimates[-1].value:.2f} {estimates[-1].ci}  true {returns[-1].value:.2f} {returns[-1].ci}", flush=True)
    fqe_values, true_values = [e.value for e in estimates], [r.value for r in returns]
    best = int(np.argmax(true_values))
    report = {
        "args": vars(args),
        "fqe": fqe_values,
        "fqe_ci": [e.ci for e in estimates],
        "true_discounted_return": true_values,
        "true_ci": [r.ci for r in returns],
        "spearman": float(stats.spearmanr(fqe_values, true_values).statistic),
        "best_relative_error": abs(fqe_values[best] - true_values[best]) / abs(true_values[best]),
        "n_transitions": buffer.size(),
        "seconds": round(time.time() - start),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
