"""
Why FQI's iterates oscillate online on CartPole-v1: what each fitted Q-iteration does to the targets, the Bellman
error on transitions the fit has not seen, and the greedy policy, next to the greedy evaluation return.

    python benchmarks/fqi_oscillation.py --seeds 0 1 --n-timesteps 50000 [--set gradient_steps=200 ...] --out F.json
    python benchmarks/fqi_oscillation.py --seeds 0 1 --n-timesteps 20000 --eval-freq 2000 --dataset BUFFER.pkl  # offline

The model is the shipped CartPole-v1 entry of ``hyperparams/fqi.yml`` (``--set key=value`` overrides a key, the
value read as YAML; ``--set learning_rate=lin_1e-3`` is the zoo's linear schedule), on ``make_vec_env(seed=seed)``,
one torch thread. At the first iteration of every round (every ``train_freq`` new transitions) and at every
iteration, before its targets are computed, it records:

- ``target_mean`` / ``target_max``: the targets ``y = r + gamma (1 - terminated) max_a' Q_k(s', a')`` of the iterate
  ``Q_k`` on the whole dataset;
- ``bellman_fitted`` / ``bellman_fresh``: the mean absolute Bellman error ``|Q_k(s, a) - y|`` on the transitions
  already fitted and on the round's new ones, which no fit has seen yet (held out);
- ``flip``: the fraction of a fixed probe set of states (the first 5000 states the run saw) whose greedy action
  ``Q_k`` changes from the iterate before; ``flip_round``: the same between the last iterates of two rounds;
- ``gap``: the median action gap ``|Q_k(s, 0) - Q_k(s, 1)|`` on the probe states, against the Bellman error.

``--set fit_lr_decay=true`` is an experiment of this script, not an option of FQI: the learning rate decays linearly
to 0 within each iteration's fit; so are ``averaging_ramp=B`` (``iterate_averaging`` growing linearly from 0 to B
over the run), ``clip_targets=true`` (targets clipped to ``[min(0, r_min), max(0, r_max)] / (1 - gamma)``),
``advantage_learning=A`` (Baird's advantage learning: ``y -= A (max_b Q_k(s, b) - Q_k(s, a))``, which widens the
action gaps) and ``normalize=true`` (observations normalized by SB3's ``VecNormalize``, as the zoo's ``normalize``).
Options of FQI's policy go through ``policy_kwargs``, e.g. ``--set "policy_kwargs=dict(net_arch=[64, 64], n_critics=2)"``.
Greedy evaluation: 10 episodes every ``--eval-freq`` steps (SB3's ``evaluate_policy`` on its own env, seeded).
"""

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from rl_zoo3.utils import linear_schedule
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, sync_envs_normalization

from sb3_course import FQI
from sb3_course.common.transitions import Transitions
from sb3_course.launcher.zoo import shipped_conf_file

ENV_ID = "CartPole-v1"
N_PROBE = 5000


def hyperparameters(overrides: list[str]) -> dict[str, Any]:
    entry = dict(yaml.safe_load(Path(shipped_conf_file("fqi")).read_text())[ENV_ID])
    for item in overrides:
        key, value = item.split("=", 1)
        entry[key] = yaml.safe_load(value)
    for key in ("n_timesteps", "policy", "n_envs"):
        entry.pop(key, None)
    entry["policy_kwargs"] = eval(entry.get("policy_kwargs", "dict()"))
    if isinstance(entry.get("learning_rate"), str) and entry["learning_rate"].startswith("lin_"):
        entry["learning_rate"] = linear_schedule(float(entry["learning_rate"][4:]))
    return entry


class ProbedFQI(FQI):
    """FQI recording, before each iteration's targets, what the iterate about to be frozen looks like."""

    records: list[dict[str, Any]]
    _probe: np.ndarray | None = None
    _last_greedy: np.ndarray | None = None
    _round_greedy: np.ndarray | None = None
    _fitted_size = 0

    fit_lr_decay = False  # experimental: the learning rate decays linearly to 0 within each iteration's fit
    averaging_ramp = 0.0  # experimental: iterate_averaging grows linearly from 0 to this over the run

    def train(self, gradient_steps: int, batch_size: int) -> None:
        if self.averaging_ramp:
            self.iterate_averaging = self.averaging_ramp * (1.0 - self._current_progress_remaining)
        super().train(gradient_steps, batch_size)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.fit_lr_decay:
            optimizer, step, count = self.policy.optimizer, self.policy.optimizer.step, [0]

            def decayed_step(*args: Any, **kwargs: Any) -> Any:
                base = self.lr_schedule(self._current_progress_remaining)
                for group in optimizer.param_groups:
                    group["lr"] = base * (1 - (count[0] % self.gradient_steps) / self.gradient_steps)
                count[0] += 1
                return step(*args, **kwargs)

            optimizer.step = decayed_step  # type: ignore[method-assign]

    def _q(self, obs: np.ndarray) -> th.Tensor:
        with th.no_grad():
            return self.policy.q_values(self._to_tensor(obs))  # type: ignore[arg-type]

    clip_targets = False  # experimental: targets clipped to the returns the dataset's rewards allow
    advantage_learning = 0.0  # experimental: y -= alpha (max_b Q_k(s, b) - Q_k(s, a)), Baird's advantage learning

    def compute_targets(self, data: Transitions) -> th.Tensor:
        targets = super().compute_targets(data)
        if self.clip_targets:
            # every return lies in [min(0, r_min), max(0, r_max)] / (1 - gamma)
            low, high = min(0.0, float(data.rewards.min())), max(0.0, float(data.rewards.max()))
            targets.clamp_(low / (1 - self.gamma), high / (1 - self.gamma))
        # Q_k(s, .) and Q_k(s, a) on the whole dataset, once: for advantage learning and for the Bellman errors
        q_s = self._q(np.asarray(data.observations))
        q_sa = q_s.gather(1, th.as_tensor(data.actions).long().reshape(-1, 1)).flatten()
        if self.advantage_learning:
            targets -= self.advantage_learning * (q_s.max(dim=1).values - q_sa)
        if not hasattr(self, "records"):
            self.records = []
        if self._probe is None:
            self._probe = np.array(data.observations[:N_PROBE])
        q_probe = self._q(self._probe)
        greedy = q_probe.argmax(dim=1).numpy()
        first_of_round = len(data) != self._fitted_size
        errors = (q_sa - targets).abs().numpy()
        record = dict(
            num_timesteps=self.num_timesteps,
            iteration=self._n_iterations,
            first_of_round=first_of_round,
            target_mean=float(targets.mean()),
            target_max=float(targets.max()),
            bellman_fitted=float(errors[: self._fitted_size].mean()) if self._fitted_size else None,
            bellman_fresh=float(errors[self._fitted_size :].mean()) if first_of_round else None,
            flip=float((greedy != self._last_greedy).mean()) if self._last_greedy is not None else None,
            gap=float((q_probe[:, 0] - q_probe[:, 1]).abs().median()),
        )
        if first_of_round:
            if self._round_greedy is not None:
                record["flip_round"] = float((greedy != self._round_greedy).mean())
            self._round_greedy = greedy
        self.records.append(record)
        self._last_greedy, self._fitted_size = greedy, len(data)
        return targets


class Evaluation(BaseCallback):
    def __init__(self, eval_freq: int, seed: int, normalize: bool = False):
        super().__init__()
        self.eval_freq, self.results = eval_freq, []
        self.eval_env = make_vec_env(ENV_ID, n_envs=1, seed=seed + 1000)
        if normalize:
            self.eval_env = VecNormalize(self.eval_env, training=False, norm_reward=False)

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            if isinstance(self.eval_env, VecNormalize):
                sync_envs_normalization(self.training_env, self.eval_env)
            mean, _ = evaluate_policy(self.model, self.eval_env, n_eval_episodes=10, deterministic=True)
            self.results.append((self.num_timesteps, float(mean)))
        return True


def run(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    th.set_num_threads(1)
    env: VecEnv = make_vec_env(ENV_ID, n_envs=1, seed=seed)
    # offline: DATASET may hold {seed}, e.g. a replay buffer per seed of the run that recorded it
    offline = dict(dataset=args.dataset.format(seed=seed), allow_pickle=True) if args.dataset else {}
    kwargs = hyperparameters(args.set)
    ProbedFQI.fit_lr_decay = bool(kwargs.pop("fit_lr_decay", False))
    ProbedFQI.averaging_ramp = float(kwargs.pop("averaging_ramp", 0.0))
    ProbedFQI.clip_targets = bool(kwargs.pop("clip_targets", False))
    ProbedFQI.advantage_learning = float(kwargs.pop("advantage_learning", 0.0))
    normalize = bool(kwargs.pop("normalize", False))  # the zoo's `normalize: "dict(norm_reward=False)"`
    if normalize:
        env = VecNormalize(env, norm_reward=False)
    model = ProbedFQI("MlpPolicy", env, seed=seed, device="cpu", **offline, **kwargs)
    evaluation = Evaluation(args.eval_freq, seed, normalize)
    model.learn(args.n_timesteps, callback=evaluation)
    return dict(seed=seed, evaluations=evaluation.results, records=model.records)


def summary(result: dict[str, Any]) -> str:
    rounds = [r for r in result["records"] if r["first_of_round"] and r["bellman_fitted"] is not None]
    mean = lambda key, rows: float(np.mean([r[key] for r in rows if r.get(key) is not None]))  # noqa: E731
    late = rounds[len(rounds) // 2 :]
    flips = [r for r in result["records"] if not r["first_of_round"] and r["flip"] is not None]
    evals = " ".join(f"{m:.0f}" for _, m in result["evaluations"])
    return (
        f"seed {result['seed']}: evals {evals}\n"
        f"  2nd half of the rounds: target mean {mean('target_mean', late):.1f}, Bellman error fitted "
        f"{mean('bellman_fitted', late):.3f} / fresh {mean('bellman_fresh', late):.3f}, median action gap "
        f"{mean('gap', late):.3f}, greedy flips per iteration {mean('flip', flips[len(flips) // 2 :]):.3f}, "
        f"per round {mean('flip_round', late):.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--n-timesteps", type=int, default=50000)
    parser.add_argument("--eval-freq", type=int, default=2500)
    parser.add_argument("--set", nargs="*", default=[], help="key=value overrides of the shipped entry")
    parser.add_argument("--dataset", default=None, help="offline: a replay buffer path, {seed} replaced by the seed")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run, args.seeds, [args] * len(args.seeds)))
    for result in results:
        print(summary(result))
    if args.out:
        Path(args.out).write_text(json.dumps(dict(set=args.set, results=results)))


if __name__ == "__main__":
    main()
