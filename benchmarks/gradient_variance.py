"""
Variance of REINFORCE's policy-gradient estimator on one frozen policy, for every baseline and return estimator.

    python benchmarks/gradient_variance.py --pretrain-steps 10000 --n-batches 200 --seed 0

A REINFORCE policy is trained briefly on CartPole-v1 (so that episode returns vary), then frozen. Its critic is fitted
to the frozen policy, and the moving-average baseline is set to the frozen policy's mean return. Then ``n_batches``
batches of ``n_episodes`` episodes are drawn, and on the *same* batches every setting computes its estimate
``g_hat = 1/N sum_i sum_t grad log pi(a_t|s_t) A_t`` (no advantage normalization, no update). Reported:

* ``across-batch variance``: ``trace(Cov[g_hat])`` measured over the batches — the estimator's true variance;
* ``train/grad_var``: the mean of the in-batch estimate REINFORCE logs, for comparison.
"""

import argparse
import json
from typing import Any

import numpy as np
import torch as th

from sb3_course import REINFORCE
from sb3_course.common.episodes import Episode

SETTINGS = [(rtg, baseline) for rtg in (False, True) for baseline in ("none", "mean", "value")]


def draw_episodes(model: REINFORCE, n_episodes: int) -> list[Episode]:
    """Run the frozen policy until ``n_episodes`` episodes are finished."""
    model.collect_rollouts(model.env, model._init_callback(None), model.rollout_buffer, 0)  # type: ignore[arg-type]
    return model.rollout_buffer.pop_finished()[:n_episodes]


def gradient_estimate(
    model: REINFORCE, episodes: list[Episode], mean_baselines: dict[bool, float]
) -> tuple[np.ndarray, float]:
    """``g_hat`` of the model's current ``baseline`` / ``reward_to_go`` on these episodes, and its in-batch variance."""
    model.mean_baseline = mean_baselines[model.reward_to_go]
    batch = model.make_batch(episodes)
    log_prob, _ = model.policy.evaluate_actions(batch.observations, batch.actions)
    grad_var = model._gradient_variance(log_prob, batch.advantages, batch.episode_index, len(episodes))
    objective = (log_prob * batch.advantages).sum() / len(episodes)
    grads = th.autograd.grad(objective, model.policy.actor_parameters())
    return th.cat([grad.flatten() for grad in grads]).numpy(), grad_var


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pretrain-steps", type=int, default=10_000)
    parser.add_argument("--n-batches", type=int, default=200)
    parser.add_argument("--n-episodes", type=int, default=8)
    parser.add_argument("--critic-batches", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)

    model = REINFORCE(
        "MlpPolicy", "CartPole-v1", n_episodes=args.n_episodes, learning_rate=1e-2, normalize_advantage=True,
        n_value_epochs=10, seed=args.seed, device="cpu",
    )  # fmt: skip
    model.learn(args.pretrain_steps)
    model.normalize_advantage = False
    model.policy.set_training_mode(False)

    # fit the critic to the frozen policy; the mean baseline is the frozen policy's mean return
    model.baseline, model.reward_to_go = "value", True
    returns: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.critic_batches):
        episodes = draw_episodes(model, args.n_episodes)
        batch = model.make_batch(episodes)
        model._fit_value(batch.observations, batch.value_targets)
        for rtg in (True, False):
            model.reward_to_go = rtg
            returns[rtg].extend(model.make_batch(episodes).returns.tolist())
        model.reward_to_go = True
    mean_baselines = {rtg: float(np.mean(values)) for rtg, values in returns.items()}

    estimates: dict[str, list[np.ndarray]] = {}
    in_batch: dict[str, list[float]] = {}
    for _ in range(args.n_batches):
        episodes = draw_episodes(model, args.n_episodes)
        for rtg, baseline in SETTINGS:
            model.reward_to_go, model.baseline = rtg, baseline
            name = f"{'reward-to-go' if rtg else 'whole-trajectory'} / {baseline}"
            gradient, grad_var = gradient_estimate(model, episodes, mean_baselines)
            estimates.setdefault(name, []).append(gradient)
            in_batch.setdefault(name, []).append(grad_var)

    results: dict[str, Any] = {"args": vars(args), "mean_return_per_step": mean_baselines}
    print(f"{'setting':32s} {'across-batch variance':>22s} {'train/grad_var (mean)':>22s}")
    for name, gradients in estimates.items():
        across = float(np.stack(gradients).var(axis=0, ddof=1).sum())
        logged = float(np.mean(in_batch[name]))
        results[name] = {"across_batch_variance": across, "mean_logged_grad_var": logged}
        print(f"{name:32s} {across:22.4g} {logged:22.4g}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
