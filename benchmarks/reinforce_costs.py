"""
What each of REINFORCE's safety checks and diagnostics costs, each measured on its own (issue 22, section 3).

    python benchmarks/reinforce_costs.py --timesteps 100000 --repeats 3

REINFORCE with its shipped CartPole-v1 hyperparameters (8 envs, as in ``benchmarks/throughput.py``), one torch thread,
``learn(timesteps)``; each variant turns one thing off and nothing else, and the variants alternate within every
repeat so that machine noise hits them alike:

* ``all on``: the shipped code with every diagnostic on (``log_grad_var=True``, the default until 2026-12-24);
* ``no finite checks``: ``sb3_course.common.finite.ENABLED = False`` (the per-step observation / reward checks, the
  targets' and the losses' checks);
* ``no grad_var``: ``log_grad_var=False`` (the per-update batched backward pass of ``train/grad_var``);
* ``no random-state restore``: ``SavesRandomState._restore_random_state`` a no-op (its only per-run cost; the state
  is otherwise read only by ``save()``).

fps = environment steps / wall-clock seconds of ``learn()``; the cost of a variant is ``1 - fps(all on) / fps(variant)``,
the share of the run's time it saves.
"""

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from throughput import alternated, learn_fps

from sb3_course import REINFORCE
from sb3_course.common import finite
from sb3_course.common.random_state import SavesRandomState


@contextmanager
def nothing_off() -> Iterator[dict[str, Any]]:
    yield {}


@contextmanager
def finite_off() -> Iterator[dict[str, Any]]:
    finite.ENABLED = False
    try:
        yield {}
    finally:
        finite.ENABLED = True


@contextmanager
def grad_var_off() -> Iterator[dict[str, Any]]:
    yield {"log_grad_var": False}


@contextmanager
def restore_off() -> Iterator[dict[str, Any]]:
    original = SavesRandomState._restore_random_state
    SavesRandomState._restore_random_state = lambda self, reset_num_timesteps: None  # type: ignore[method-assign]
    try:
        yield {}
    finally:
        SavesRandomState._restore_random_state = original  # type: ignore[method-assign]


VARIANTS: dict[str, Callable[[], Any]] = {
    "all on": nothing_off,
    "no finite checks": finite_off,
    "no grad_var": grad_var_off,
    "no random-state restore": restore_off,
}


def measure(variant: str, timesteps: int, seed: int) -> float:
    with VARIANTS[variant]() as kwargs:
        return learn_fps(REINFORCE, timesteps, seed, **{"log_grad_var": True, **kwargs})


def main() -> None:
    fps, median = alternated(__doc__ or "", list(VARIANTS), measure)
    cost = {variant: 1.0 - median["all on"] / median[variant] for variant in VARIANTS}
    print(json.dumps({"fps": fps, "median_fps": median, "share_of_time_saved": cost}))


if __name__ == "__main__":
    main()
