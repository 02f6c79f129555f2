"""
Variance of REINFORCE's policy-gradient estimator on one frozen policy, for every baseline and return estimator.

    python benchmarks/gradient_variance.py --pretrain-steps 10000 --n-batches 200 --seed 0

A REINFORCE policy is trained briefly on CartPole-v1 (so that episode returns vary), then frozen. The estimators use
``--gamma`` (default 1: undiscounted, so that all six settings estimate the same gradient, the setting in which the
lectures compare their variances; with gamma < 1 the whole-trajectory return saturates at 1 / (1 - gamma) and its
advantages, hence its gradients, shrink, which makes variances of different quantities incomparable). Its critic is fitted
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
from sb3_course.reinforce.batch import gradient_variance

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
    grad_var = gradient_variance(
        log_prob, batch.advantages, batch.episode_index, len(episodes), model.policy.actor_parameters()
    )
    objective = (log_prob * batch.advantages).sum() / len(episodes)
    grads = th.autograd.grad(objective, model.policy.actor_parameters())
    return th.cat([grad.flatten() for grad in grads]).numpy(), grad_var


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pretrain-steps", type=int, default=10_000)
    parser.add_argument("--n-batches", type=int, default=200)
    parser.add_argument("--n-episodes", type=int, default=8)
    parser.add_argument("--critic-batches", type=int, default=100)
    parser.add_argument("--critic-epochs", type=int, default=50, help="regression epochs of the critic per batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=1.0, help="discount of the estimators (1: one common gradient)")
    args = parser.parse_args()
    th.set_num_threads(1)

    model = REINFORCE(
        "MlpPolicy", "CartPole-v1", n_episodes=args.n_episodes, learning_rate=1e-2, normalize_advantage=True,
        n_value_epochs=args.critic_epochs, seed=args.seed, device="cpu",
    )  # fmt: skip
    model.learn(args.pretrain_steps)
    model.normalize_advantage = False
    model.gamma = args.gamma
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
    # how well the critic fits the frozen policy's returns, on fresh episodes
    batch = model.make_batch(draw_episodes(model, 4 * args.n_episodes))
    residual = (batch.value_targets - batch.baselines).var() / batch.value_targets.var()
    explained_variance = 1.0 - float(residual)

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

    results: dict[str, Any] = {
        "args": vars(args),
        "mean_return_per_step": mean_baselines,
        "critic_explained_variance": explained_variance,
    }
    print(f"critic explained variance on fresh episodes: {explained_variance:.3f}")
    # with gamma = 1 every setting estimates the same gradient: their means should point the same way
    overall = np.mean([np.mean(gradients, axis=0) for gradients in estimates.values()], axis=0)
    print(f"{'setting':32s} {'across-batch variance':>22s} {'train/grad_var (mean)':>22s} {'cos(mean, overall mean)':>24s}")
    for name, gradients in estimates.items():
        stacked = np.stack(gradients)
        across = float(stacked.var(axis=0, ddof=1).sum())
        logged = float(np.mean(in_batch[name]))
        mean = stacked.mean(axis=0)
        cosine = float(mean @ overall / (np.linalg.norm(mean) * np.linalg.norm(overall)))
        results[name] = {"across_batch_variance": across, "mean_logged_grad_var": logged, "cosine_to_overall_mean": cosine}
        print(f"{name:32s} {across:22.4g} {logged:22.4g} {cosine:24.3f}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
