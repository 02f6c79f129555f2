"""
``sb3-course evaluate-offline``: rank saved models by their FQE estimate from a dataset, and, given the env, check the
ranking against Monte-Carlo returns (see docs/algorithms/fqe.md).
"""

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy import stats

from sb3_course.common.eval_bound import DEFAULT_EVAL_MAX_EPISODE_STEPS, bound_eval_env
from sb3_course.offline.fqe import FQE, FQEResult, mean_with_ci


@dataclass
class MonteCarloResult:
    """The discounted return of a policy from the env's initial states, measured by running it."""

    #: mean discounted return over the episodes
    value: float
    #: bootstrap confidence interval of the mean
    ci: tuple[float, float]
    #: number of episodes
    n_episodes: int


def discounted_returns(
    fqe: FQE, env_id: str, n_episodes: int, gamma: float, seed: int = 0, eval_max_episode_steps: int | None = None
) -> MonteCarloResult:
    """
    Run the policy that ``fqe`` evaluates (the same actions: its probabilities, or its greedy action with
    ``deterministic``) for ``n_episodes`` episodes. Where the env has no time limit of its own, an episode stops
    after ``eval_max_episode_steps`` steps, truncated, with a warning (:mod:`sb3_course.common.eval_bound`).

    :param fqe: the evaluation, whose policy is run
    :param env_id: the env the dataset comes from
    :param n_episodes: episodes to run
    :param gamma: discount factor
    :param seed: seed of the env's resets and of the sampled actions
    :param eval_max_episode_steps: the bound; None: 10_000, or the launcher's ``--eval-max-episode-steps``
    :return: the mean of ``sum_t gamma^t r_t`` over the episodes, with its CI
    """
    env = bound_eval_env(gym.make(env_id), eval_max_episode_steps)
    rng = np.random.default_rng(seed)
    returns = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        total, discount, done = 0.0, 1.0, False
        while not done:
            batch = (
                {key: np.asarray(value)[None] for key, value in obs.items()}
                if isinstance(obs, dict)
                else np.asarray(obs)[None]
            )
            if isinstance(fqe.action_space, spaces.Discrete):
                # a ~ pi(.|s), the probabilities FQE takes the expectation over
                probs = fqe.policy_of(batch)[0].astype(np.float64)
                action = int(rng.choice(len(probs), p=probs / probs.sum())) + int(fqe.action_space.start)
            else:
                action = fqe.model.predict(batch, deterministic=fqe.n_action_samples == 0)[0][0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += discount * float(reward)
            discount *= gamma
            done = terminated or truncated
        returns.append(total)
    env.close()
    value, ci = mean_with_ci(np.array(returns), seed)
    return MonteCarloResult(value, ci, n_episodes)


def main(prog: str, argv: Sequence[str]) -> None:
    """The FQE estimate of each model from a dataset; with ``--env``, beside its Monte-Carlo return and the ranking."""
    parser = argparse.ArgumentParser(prog=prog, description=main.__doc__)
    parser.add_argument("--algo", help="algorithm of the models (any name of `sb3-course train --algo`, e.g. ppo)")
    parser.add_argument("--model", nargs="+", required=True, help="saved models (.zip) to evaluate")
    parser.add_argument(
        "--dataset", required=True, help="local Minari dataset id (or a .pkl replay buffer, with --allow-pickle)"
    )
    parser.add_argument("--allow-pickle", action="store_true", help="read a .pkl dataset, which runs what it holds")
    parser.add_argument("--env", help="also run each model in this env: Monte-Carlo discounted returns")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes per model with --env")
    parser.add_argument(
        "--eval-max-episode-steps",
        type=_positive_int,
        default=DEFAULT_EVAL_MAX_EPISODE_STEPS,
        metavar="N",
        help="with --env, stop an episode after N steps where the env has no time limit of its own (truncated)",
    )
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--n-iterations", type=int, default=None, help="K (default: FQE's, five horizons 1 / (1 - gamma))")
    parser.add_argument("--gradient-steps", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--net-arch", type=int, nargs="*", default=None,
                        help="hidden layers of the Q-network (default: FQE's, [64, 64] for Discrete actions)")  # fmt: skip
    parser.add_argument("--deterministic", action="store_true", help="evaluate the greedy action, not the probabilities")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    args = parser.parse_args(argv)
    if args.eval_episodes < 1:
        parser.error(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    estimates: list[FQEResult] = []
    returns: list[MonteCarloResult] = []
    for path in args.model:
        fqe = FQE(path, args.dataset, gamma=args.gamma, n_iterations=args.n_iterations, gradient_steps=args.gradient_steps,
                  batch_size=args.batch_size, learning_rate=args.learning_rate, net_arch=args.net_arch,
                  deterministic=args.deterministic, algo=args.algo, allow_pickle=args.allow_pickle, seed=args.seed,
                  device=args.device)  # fmt: skip
        estimates.append(fqe.fit())
        line = f"{path}: FQE {_interval(estimates[-1])} over {estimates[-1].n_episodes} initial states"
        if args.env is not None:
            returns.append(
                discounted_returns(fqe, args.env, args.eval_episodes, args.gamma, args.seed, args.eval_max_episode_steps)
            )
            line += f" | Monte-Carlo {_interval(returns[-1])} over {args.eval_episodes} episodes"
        print(line, flush=True)
    if len(args.model) > 1:
        order = np.argsort([-estimate.value for estimate in estimates], kind="stable")
        print("Ranking by FQE (best first): " + ", ".join(args.model[i] for i in order))
        if returns:
            fqe_values, mc_values = [e.value for e in estimates], [r.value for r in returns]
            if np.ptp(fqe_values) == 0 or np.ptp(mc_values) == 0:
                print("Spearman rank correlation of FQE with the Monte-Carlo returns: undefined (tied values)")
            else:
                rho = stats.spearmanr(fqe_values, mc_values).statistic
                print(f"Spearman rank correlation of FQE with the Monte-Carlo returns: {rho:.3f}")


def _positive_int(text: str) -> int:
    """argparse's type of ``--eval-max-episode-steps``: an error naming the value unless it is an integer >= 1"""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _interval(result: FQEResult | MonteCarloResult) -> str:
    return f"{result.value:.3f} [{result.ci[0]:.3f}, {result.ci[1]:.3f}]"
