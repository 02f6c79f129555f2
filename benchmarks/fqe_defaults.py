"""
How accurate is FQE with given settings? The worst ``|Q_fqe(s, a) - Q^pi(s, a)|`` over every (s, a) of FrozenLake-v1
(Discrete observations, no wrapper), against the exact ``Q^pi`` of ``sb3_course.planning``.

    OMP_NUM_THREADS=1 python benchmarks/fqe_defaults.py --preset defaults --seeds 10 11 12 13 14

Four cases: ``is_slippery`` True and False, each with a greedy policy (QLearning's, 2000 steps, seed 0) and a
stochastic one (an untrained PPO, seed 0, whose action head is redrawn as ``N(0, 3)`` from a seeded generator: far
from uniform). The dataset holds every outcome ``(p, s', r, terminated)`` of every ``P[s][a]``, ``6 p`` times: its
empirical MDP is the MDP, so the only errors left are FQE's own (the regression's noise, the bias of K backups).
``gamma=0.9``. Each ``--preset`` is a set of FQE settings (``defaults``: FQE's own); ``--seeds`` are FQE's seeds (the
Q-network and the minibatches). Prints, as one markdown row, the worst error of each case over the seeds, the worst of
all, and the seconds per fit.
"""

import argparse
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.utils import ConstantSchedule
from torch.optim.swa_utils import AveragedModel

from sb3_course import FQE, QLearning
from sb3_course.planning import TabularMDP, policy_evaluation
from sb3_course.planning.dynamic_programming import q_from_v

GAMMA = 0.9
# copies of each (s, a): an outcome of probability p appears p * COPIES times (1/3 -> 2, 1 -> 6)
COPIES = 6
CASES = [(slippery, kind) for slippery in (True, False) for kind in ("greedy", "stochastic")]
# the FQE defaults before this benchmark: K=500, S=50, batch 256, constant Adam 1e-3, [256, 256]
OLD = dict(n_iterations=500, final_batch_size=None, learning_rate=ConstantSchedule(1e-3), net_arch=[256, 256])
CONSTANT = dict(final_batch_size=None, learning_rate=ConstantSchedule(1e-3))
PRESETS: dict[str, dict[str, Any]] = {
    "old": OLD,
    "old-K50": {**OLD, "n_iterations": 50},
    "K50-64x64": {**CONSTANT, "n_iterations": 50, "net_arch": [64, 64]},
    "averaged": {**CONSTANT, "n_iterations": 50, "net_arch": [64, 64], "averaged_fraction": 0.5},
    "decay": {"n_iterations": 50, "net_arch": [64, 64], "final_batch_size": None},
    "decay-256x256": {"n_iterations": 50, "net_arch": [256, 256], "final_batch_size": None},
    "decay-averaged": {"n_iterations": 50, "net_arch": [64, 64], "final_batch_size": None, "averaged_fraction": 0.5},
    "decay-batch1024": {"n_iterations": 50, "net_arch": [64, 64], "batch_size": 1024, "final_batch_size": None},
    "decay-K100": {"n_iterations": 100, "net_arch": [64, 64], "final_batch_size": None},
    "decay-final2048": {"n_iterations": 50, "net_arch": [64, 64], "final_batch_size": 2048},
    "decay-S20-final2048": {"n_iterations": 50, "net_arch": [64, 64], "gradient_steps": 20, "final_batch_size": 2048},
    "decay-S20-final4096": {"n_iterations": 50, "net_arch": [64, 64], "gradient_steps": 20, "final_batch_size": 4096},
    "defaults": {},
}


class AveragedFQE(FQE):
    """FQE whose final Q-network is the mean of the iterates of its last ``averaged_fraction`` of iterations."""

    def __init__(self, *args: Any, averaged_fraction: float, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.first_averaged = round((1.0 - averaged_fraction) * self.n_iterations)
        self.averaged = AveragedModel(self.q_net)  # the running mean of the parameters (torch's SWA)
        self.iteration = 0

    def regress(self, targets: th.Tensor, batch_size: int, when: str) -> None:
        super().regress(targets, batch_size, when)
        if self.iteration >= self.first_averaged:
            self.averaged.update_parameters(self.q_net)
        self.iteration += 1
        if self.iteration == self.n_iterations:
            self.q_net.load_state_dict(self.averaged.module.state_dict())


def exact_dataset(env: gym.Env) -> ReplayBuffer:
    """Every outcome ``(p, s', r, terminated)`` of every ``P[s][a]``, ``p * COPIES`` times, Discrete observations."""
    rows = []
    for s, actions in env.unwrapped.P.items():  # type: ignore[attr-defined]
        for a, outcomes in actions.items():
            for probability, next_s, reward, terminated in outcomes:
                rows += [(s, a, reward, next_s, terminated)] * round(probability * COPIES)
    buffer = ReplayBuffer(len(rows), env.observation_space, env.action_space, device="cpu")
    s, a, r, next_s, terminated = (np.array(column) for column in zip(*rows, strict=True))
    buffer.observations[:, 0, 0], buffer.next_observations[:, 0, 0] = s, next_s
    buffer.actions[:, 0, 0], buffer.rewards[:, 0], buffer.dones[:, 0] = a, r, terminated
    buffer.full, buffer.pos = True, 0
    return buffer


def make_policy(env: gym.Env, kind: str) -> tuple[BaseAlgorithm, np.ndarray]:
    """:return: the model FQE evaluates and its ``pi(a|s)``, ``(n_states, n_actions)``"""
    states = np.arange(env.observation_space.n)  # type: ignore[attr-defined]
    if kind == "greedy":
        model: BaseAlgorithm = QLearning("TabularPolicy", env, gamma=GAMMA, seed=0)
        model.learn(2000)
        return model, np.eye(4)[model.predict(states, deterministic=True)[0]]
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    weight = model.policy.action_net.weight  # type: ignore[union-attr]
    with th.no_grad():
        weight.copy_(3.0 * th.randn(weight.shape, generator=th.Generator().manual_seed(0)))
        probs = model.policy.get_distribution(model.policy.obs_to_tensor(states)[0]).distribution.probs  # type: ignore[attr-defined]
    return model, probs.numpy().astype(np.float64)


def worst_error(fqe: FQE, q_pi: np.ndarray) -> float:
    """:return: ``max_{s, a} |Q_fqe(s, a) - Q^pi(s, a)|``"""
    n_states, n_actions = q_pi.shape
    q = fqe.q_values(np.repeat(np.arange(n_states), n_actions), np.tile(np.arange(n_actions), n_states))
    return float(np.abs(q.reshape(n_states, n_actions) - q_pi).max())


def case(slippery: bool, kind: str) -> tuple[BaseAlgorithm, ReplayBuffer, np.ndarray]:
    """:return: the model, the exact dataset and the exact ``Q^pi`` of one case"""
    env = gym.make("FrozenLake-v1", is_slippery=slippery)
    mdp = TabularMDP.from_env(env)
    model, policy = make_policy(env, kind)
    return model, exact_dataset(env), q_from_v(mdp, policy_evaluation(mdp, policy, GAMMA), GAMMA)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=list(PRESETS), default="defaults")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="FQE seeds")
    args = parser.parse_args()
    th.set_num_threads(1)
    settings = dict(PRESETS[args.preset])
    averaged_fraction = settings.pop("averaged_fraction", None)
    make: Callable[..., FQE] = FQE if averaged_fraction is None else AveragedFQE
    extra = {} if averaged_fraction is None else {"averaged_fraction": averaged_fraction}
    worst, seconds = {}, []
    for slippery, kind in CASES:
        model, buffer, q_pi = case(slippery, kind)
        errors = []
        for seed in args.seeds:
            start = time.perf_counter()
            fqe = make(model, buffer, gamma=GAMMA, seed=seed, device="cpu", **settings, **extra)
            fqe.fit()
            seconds.append(time.perf_counter() - start)
            errors.append(worst_error(fqe, q_pi))
        worst[f"{'slippery' if slippery else 'not slippery'}, {kind}"] = max(errors)
        print(f"{slippery=} {kind}: {[round(e, 4) for e in errors]}", flush=True)
    cells = " | ".join(f"{value:.4f}" for value in worst.values())
    print(f"| {args.preset} | {cells} | **{max(worst.values()):.4f}** | {np.median(seconds):.1f} |")


if __name__ == "__main__":
    main()
