"""
Speed of FQI's target pass and peak memory with a large dataset.

    python benchmarks/fqi_target_pass.py --n-transitions 1000000 --net-arch 256 256 --num-threads 2 --repeats 3

Fills a CartPole-v1 replay buffer with ``n_transitions`` synthetic transitions (random observations, actions,
rewards, terminations), then times ``compute_targets`` over the whole dataset (``r + gamma (1 - terminated) max Q``,
MLP ``net_arch``, chunks of ``target_batch_size``) and runs ``--iterations`` fitted Q-iterations on it. Reports
transitions/s of the target pass (best and median of the repeats) and the process' peak resident memory.
"""

import argparse
import json
import resource
import time

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

from sb3_course import FQI


def fill_synthetic(model: FQI) -> None:
    """Fills the model's whole replay buffer with random CartPole-v1-shaped transitions (seeded)."""
    buffer, rng = model.replay_buffer, np.random.default_rng(0)
    buffer.observations[:] = rng.standard_normal(buffer.observations.shape, dtype=np.float32)
    buffer.next_observations[:] = rng.standard_normal(buffer.next_observations.shape, dtype=np.float32)
    buffer.actions[:] = rng.integers(0, 2, size=buffer.actions.shape)
    buffer.rewards[:] = 1.0
    buffer.dones[:] = rng.random(buffer.dones.shape) < 0.02
    buffer.full, buffer.pos = True, 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-transitions", type=int, default=1_000_000)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--num-threads", type=int, default=2)
    parser.add_argument("--target-batch-size", type=int, default=4096)
    parser.add_argument("--double-q", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=2)
    args = parser.parse_args()
    th.set_num_threads(args.num_threads)

    model = FQI(
        "MlpPolicy", "CartPole-v1", buffer_size=args.n_transitions, target_batch_size=args.target_batch_size,
        double_q=args.double_q, gradient_steps=100, n_iterations=1, policy_kwargs=dict(net_arch=args.net_arch),
        seed=0, device="cpu",
    )  # fmt: skip
    fill_synthetic(model)
    n = args.n_transitions

    data = model.transitions()
    assert len(data) == n
    seconds = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        targets = model.compute_targets(data)
        seconds.append(time.perf_counter() - start)
    assert targets.shape == (n,) and th.isfinite(targets).all()
    model.set_logger(configure(None, []))
    start = time.perf_counter()
    for _ in range(args.iterations):
        model.train(gradient_steps=100, batch_size=256)
    train_seconds = time.perf_counter() - start
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rates = sorted(n / s for s in seconds)
    print(
        json.dumps(
            {
                "args": vars(args),
                "target_pass_seconds": seconds,
                "transitions_per_s_best": rates[-1],
                "transitions_per_s_median": rates[len(rates) // 2],
                "iterations_seconds (each: targets + 100 steps)": train_seconds,
                "peak_rss_mib": peak_mib,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
