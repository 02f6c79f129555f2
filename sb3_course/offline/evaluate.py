"""
The Monte-Carlo side of ``sb3-course evaluate-offline``, which ranks saved models by their FQE estimate from a
dataset and, given the env, checks the ranking against the discounted returns measured here (docs/algorithms/fqe.md).
"""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_course.common.eval_bound import bound_eval_env
from sb3_course.offline.fqe import FQE, mean_with_ci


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
