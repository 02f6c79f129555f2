"""
``sb3-course evaluate-offline``: rank saved models by their FQE estimate from a dataset, and, given the env, check the
ranking against Monte-Carlo returns (:mod:`sb3_course.offline.evaluate`, docs/algorithms/fqe.md).
"""

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

from sb3_course.launcher import registry
from sb3_course.launcher.zoo import register_with_zoo

if TYPE_CHECKING:
    from sb3_course.offline.evaluate import MonteCarloResult
    from sb3_course.offline.fqe import FQEResult

HELP = "rank saved models by Fitted Q Evaluation of a dataset (sb3_course.FQE)"


def run(prog: str, argv: Sequence[str]) -> None:
    """The FQE estimate of each model from a dataset; with ``--env``, beside its Monte-Carlo return and the ranking."""
    parser = argparse.ArgumentParser(prog=prog, description=run.__doc__)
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
        default=None,  # (DEFAULT_EVAL_MAX_EPISODE_STEPS, set after parsing: its module imports SB3)
        metavar="N",
        help="with --env, stop an episode after N steps where the env has no time limit of its own (truncated)",
    )
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--n-iterations", type=int, default=None, help="K (default: FQE's, five horizons 1 / (1 - gamma))")
    parser.add_argument("--gradient-steps", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument(
        "--net-arch",
        type=int,
        nargs="*",
        default=None,
        help="hidden layers of the Q-network (default: FQE's, [64, 64] for Discrete actions)",
    )
    parser.add_argument("--deterministic", action="store_true", help="evaluate the greedy action, not the probabilities")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    args = parser.parse_args(argv)
    register_with_zoo(*([args.algo] if args.algo else []))
    import numpy as np
    from rl_zoo3.utils import ALGOS
    from scipy import stats
    from stable_baselines3.common.utils import get_device

    from sb3_course.common.eval_bound import DEFAULT_EVAL_MAX_EPISODE_STEPS
    from sb3_course.common.safe_load import safe_load
    from sb3_course.offline.evaluate import discounted_returns
    from sb3_course.offline.fqe import FQE

    if args.eval_max_episode_steps is None:
        args.eval_max_episode_steps = DEFAULT_EVAL_MAX_EPISODE_STEPS
    if args.eval_episodes < 1:
        parser.error(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    estimates: list[FQEResult] = []
    returns: list[MonteCarloResult] = []
    # a name of the launcher (a plugin's, an ad hoc class path, the zoo's ppo_lstm): the class it names loads the zips
    algo_class = ALGOS.get(registry.zoo_name(args.algo)) if args.algo else None
    for path in args.model:
        model = path if algo_class is None else safe_load(path, device=get_device(args.device), algo=algo_class)
        fqe = FQE(
            model,
            args.dataset,
            gamma=args.gamma,
            n_iterations=args.n_iterations,
            gradient_steps=args.gradient_steps,
            batch_size=args.batch_size,
            learning_rate=args.learning_rate,
            net_arch=args.net_arch,
            deterministic=args.deterministic,
            algo=None if algo_class else args.algo,
            allow_pickle=args.allow_pickle,
            seed=args.seed,
            device=args.device,
        )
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


def _interval(result: "FQEResult | MonteCarloResult") -> str:
    return f"{result.value:.3f} [{result.ci[0]:.3f}, {result.ci[1]:.3f}]"
