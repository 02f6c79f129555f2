"""
FQI's critics in one batched pass against plain-torch loops of the same shapes, measured in one process, alternated.

    OMP_NUM_THREADS=1 python benchmarks/fqi_ensemble.py --n-transitions 200000 --repeats 5

For n_critics = 1 and 3 (``--n-critics``), on ``n_transitions`` synthetic CartPole-v1 transitions, the shipped
``[64, 64]`` network and one torch thread:

* the target pass: ``FQI.compute_targets`` over the whole dataset against a plain loop doing the same work (chunks
  of ``target_batch_size`` of numpy observations to tensors, ``n`` ``nn.Sequential`` one after the other, their
  minimum, the max over actions, ``r + gamma (1 - terminated) V``), and the same loop with FQI's own chunks
  (``target_batch_size / n_critics``);
* the gradient step: ``FQI.train`` with ``n_iterations=1`` (its target pass subtracted, measured on its own)
  against a plain loop of minibatch steps (a Python sum of the ``n`` Huber losses, Adam, gradient clipping).

Reports transitions/s (target pass) and gradient steps/s, each the median of the repeats, and the ratio FQI / plain.
Run it with an older tree first on ``PYTHONPATH`` to measure that tree's FQI against the same plain loops.
``--sweep-chunks 512 1024 1365 2048 4096 --n-critics 3`` measures only the target pass, FQI's and the plain loop's,
with each chunk size.
"""

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch as th
from fqi_target_pass import fill_synthetic
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn import functional as F

from sb3_course import FQI


def optimizer_kwargs(args: argparse.Namespace) -> dict[str, object]:
    return {} if args.optimizer_kwargs is None else {"optimizer_kwargs": json.loads(args.optimizer_kwargs)}


def make_model(args: argparse.Namespace, n_critics: int) -> FQI:
    model = FQI(
        "MlpPolicy",
        "CartPole-v1",
        buffer_size=args.n_transitions,
        target_batch_size=args.target_batch_size,
        gradient_steps=args.gradient_steps,
        n_iterations=1,
        batch_size=args.batch_size,
        policy_kwargs=dict(net_arch=args.net_arch, n_critics=n_critics, **optimizer_kwargs(args)),
        seed=0,
        device="cpu",
    )
    fill_synthetic(model)
    model.set_logger(configure(None, []))
    return model


def plain_target_pass(nets: list[nn.Sequential], model: FQI, chunk: int) -> Callable[[], th.Tensor]:
    data, gamma = model.transitions(), model.gamma

    def run() -> th.Tensor:
        targets = th.empty(len(data))
        with th.no_grad():
            for start in range(0, len(data), chunk):
                rows = slice(start, start + chunk)
                next_obs = th.as_tensor(data.next_observations[rows])
                q_values = th.stack([net(next_obs) for net in nets]).min(dim=0).values
                rewards = th.as_tensor(data.rewards[rows])
                not_terminal = 1.0 - th.as_tensor(data.terminated[rows])
                targets[rows] = rewards + gamma * not_terminal * q_values.max(dim=1).values
        return targets

    return run


def plain_gradient_steps(args: argparse.Namespace, nets: list[nn.Sequential], model: FQI) -> Callable[[], None]:
    data = model.transitions()
    parameters = [p for net in nets for p in net.parameters()]
    optimizer = th.optim.Adam(parameters, lr=1e-3)
    targets = th.as_tensor(data.rewards)
    rng = np.random.default_rng(0)

    def run() -> None:
        for _ in range(args.gradient_steps):
            rows = rng.integers(0, len(data), size=args.batch_size)
            obs = th.as_tensor(data.observations[rows])
            actions = th.as_tensor(data.actions[rows]).long().reshape(-1, 1)
            y = targets[rows]
            loss = sum(F.smooth_l1_loss(net(obs).gather(1, actions).flatten(), y) for net in nets)
            optimizer.zero_grad()
            loss.backward()  # type: ignore[union-attr]
            th.nn.utils.clip_grad_norm_(parameters, 10.0)
            optimizer.step()
            float(loss.detach())  # the per-step host read of the old FQI (and of most training loops)

    return run


def seconds(run: Callable[[], object]) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def measure(args: argparse.Namespace, n_critics: int) -> dict[str, object]:
    model = make_model(args, n_critics)
    th.manual_seed(0)
    nets = [nn.Sequential(*create_mlp(4, 2, args.net_arch)) for _ in range(n_critics)]
    data = model.transitions()

    def fqi_pass() -> th.Tensor:
        return model.compute_targets(data)

    plain_pass = plain_target_pass(nets, model, args.target_batch_size)
    # FQI's chunks are target_batch_size / n_critics: the plain loop with the same chunks too
    plain_same_chunk = plain_target_pass(nets, model, args.target_batch_size // n_critics)
    plain_steps = plain_gradient_steps(args, nets, model)

    def fqi_steps() -> None:
        model.train(gradient_steps=args.gradient_steps, batch_size=args.batch_size)

    runs = dict(
        fqi_pass=fqi_pass,
        plain_pass=plain_pass,
        plain_same_chunk=plain_same_chunk,
        fqi_train=fqi_steps,
        plain_steps=plain_steps,
    )
    times: dict[str, list[float]] = {name: [] for name in runs}
    for run in runs.values():
        run()  # warm-up
    for _ in range(args.repeats):  # alternated
        for name, run in runs.items():
            times[name].append(seconds(run))
    median = {name: statistics.median(values) for name, values in times.items()}
    # FQI.train = one target pass + S steps: its steps alone are the difference
    fqi_step_seconds = median["fqi_train"] - median["fqi_pass"]
    n = args.n_transitions
    return {
        "target_pass_per_s": {
            "fqi": n / median["fqi_pass"],
            "plain": n / median["plain_pass"],
            "plain_same_chunk": n / median["plain_same_chunk"],
        },
        "target_pass_ratio": median["plain_pass"] / median["fqi_pass"],
        "target_pass_ratio_same_chunk": median["plain_same_chunk"] / median["fqi_pass"],
        "gradient_steps_per_s": {
            "fqi": args.gradient_steps / fqi_step_seconds,
            "plain": args.gradient_steps / median["plain_steps"],
        },
        "gradient_step_ratio": median["plain_steps"] / fqi_step_seconds,
        "seconds": times,
    }


def sweep_chunks(args: argparse.Namespace, n_critics: int) -> dict[str, float]:
    """The target pass (transitions/s, medians) of FQI and of the plain loop with chunks of each of ``--sweep-chunks``."""
    model = make_model(args, n_critics)
    th.manual_seed(0)
    nets = [nn.Sequential(*create_mlp(4, 2, args.net_arch)) for _ in range(n_critics)]
    data = model.transitions()
    runs: dict[str, Callable[[], object]] = {}
    for chunk in args.sweep_chunks:

        def fqi_pass(chunk: int = chunk) -> th.Tensor:
            model.target_batch_size = chunk * n_critics  # FQI divides it by n_critics
            return model.compute_targets(data)

        runs[f"fqi_{chunk}"] = fqi_pass
        runs[f"plain_{chunk}"] = plain_target_pass(nets, model, chunk)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for run in runs.values():
        run()
    for _ in range(args.repeats):
        for name, run in runs.items():
            times[name].append(seconds(run))
    return {name: args.n_transitions / statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-transitions", type=int, default=200_000)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--n-critics", type=int, nargs="+", default=[1, 3])
    parser.add_argument("--target-batch-size", type=int, default=4096)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--gradient-steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sweep-chunks", type=int, nargs="+", help="only the target pass, with these chunk sizes")
    parser.add_argument("--optimizer-kwargs", help="FQI's optimizer_kwargs as JSON, e.g. '{\"fused\": false}'")
    args = parser.parse_args()
    th.set_num_threads(1)
    results: dict[str, object] = {"args": vars(args)}
    for n_critics in args.n_critics:
        measured = sweep_chunks(args, n_critics) if args.sweep_chunks else measure(args, n_critics)
        results[f"n_critics={n_critics}"] = measured
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
