"""``sb3-course collect``: record a local Minari dataset with a saved model (any zoo algorithm) or uniform random actions."""

import argparse
from functools import partial
from typing import Any

from sb3_course.launcher import registry
from sb3_course.launcher.files import check_dataset_id, check_saved_by, model_file
from sb3_course.launcher.zoo import register_with_zoo

HELP = "record a local Minari dataset with a saved model or random actions (for offline FQI)"


def run(prog: str, argv: list[str]) -> None:
    """Record a local Minari dataset with a saved model (any zoo algorithm) or uniform random actions."""
    parser = argparse.ArgumentParser(prog=prog, description=run.__doc__)
    parser.add_argument("--env", required=True, help="environment ID")
    policy = parser.add_mutually_exclusive_group(required=True)
    policy.add_argument("--random", action="store_true", help="uniform random actions")
    policy.add_argument("--model", help="path of a saved model (.zip) to run greedily")
    parser.add_argument("--algo", help="algorithm of --model (any name of `sb3-course train --algo`)")
    parser.add_argument("--n-steps", type=int, required=True, help="number of transitions to record")
    parser.add_argument("--dataset-id", required=True, help="Minari dataset id, namespace/name-vN (e.g. cartpole/dqn-v0)")
    parser.add_argument("--epsilon", type=float, default=0.0, help="probability of a random action instead of the model's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--trust-pickle", action="store_true", help="load --model with the zoo's load, which un-pickles it")
    args = parser.parse_args(argv)
    register_with_zoo(*([args.algo] if args.algo else []))
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import UnsafeFileError, safe_load
    from sb3_course.offline.collect import collect_dataset

    model = None
    if args.model is not None:
        algo = registry.zoo_name(args.algo) if args.algo else None
        if algo is None or algo not in ALGOS:
            parser.error(f"--model needs --algo, one of: {', '.join(sorted(ALGOS))} (got {args.algo!r})")
        path = model_file(args.model, "--model")
        check_saved_by(path, algo, ALGOS[algo])
        small_buffer: dict[str, Any] = {"buffer_size": 1} if registry.off_policy(algo) else {}
        try:
            load = ALGOS[algo].load if args.trust_pickle else partial(safe_load, algo=ALGOS[algo])
            model = load(path, device=args.device, **small_buffer)
        except UnsafeFileError as error:
            parser.error(f"{error} (--trust-pickle to un-pickle it)")
    check_dataset_id(args.dataset_id)
    dataset = collect_dataset(args.env, args.dataset_id, args.n_steps, model=model, epsilon=args.epsilon, seed=args.seed)
    print(f"Recorded {dataset.total_steps} steps in {dataset.total_episodes} episodes as Minari dataset {args.dataset_id!r}")
