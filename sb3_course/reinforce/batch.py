"""The batch of one REINFORCE update, its critic values, the variance of its gradient (see docs/algorithms/reinforce.md)."""

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import obs_as_tensor

from sb3_course.common.episodes import Episode
from sb3_course.common.obs import add_batch_dim, join
from sb3_course.common.returns import monte_carlo_returns
from sb3_course.reinforce.policies import REINFORCEPolicy


@dataclass
class EpisodeBatch:
    """
    The finished episodes of one update, flattened over time.

    :param observations: ``s_t`` of every step (tensor, or dict of tensors)
    :param actions: ``a_t`` of every step
    :param episode_index: index of the episode each step belongs to
    :param returns: return estimate ``G_t`` (reward-to-go) or ``R(tau)`` of every step
    :param value_targets: Monte-Carlo reward-to-go ``G_t`` of every step, the regression target of ``V_phi``
    :param baselines: ``b(s_t)`` of every step
    :param advantages: ``returns - baselines``, normalized if ``normalize_advantage``
    """

    observations: PyTorchObs
    actions: th.Tensor
    episode_index: th.Tensor
    returns: th.Tensor
    value_targets: th.Tensor
    baselines: th.Tensor
    advantages: th.Tensor


def episode_returns(episodes: list[Episode], gamma: float, reward_to_go: bool, last_values: np.ndarray) -> np.ndarray:
    """
    :param episodes: finished episodes
    :param gamma: discount factor
    :param reward_to_go: ``G_t`` of every step, or ``R(tau)`` of its episode
    :param last_values: ``V(s_T)`` of every episode, bootstrapped where it was truncated (0 where it terminated)
    :return: the returns of every step, concatenated over the episodes
    """
    return np.concatenate(
        [
            monte_carlo_returns(episode.rewards, gamma, reward_to_go, last_value)
            for episode, last_value in zip(episodes, last_values, strict=True)
        ]
    )


def gradient_variance(
    log_prob: th.Tensor, advantages: th.Tensor, episode_index: th.Tensor, n: int, params: list[th.nn.Parameter]
) -> float:
    """
    ``trace(Cov[g_i]) / N`` with ``g_i = sum_t grad log pi(a_t|s_t) A_t`` the gradient of episode ``i``: the variance of
    the estimator ``1/N sum_i g_i``.

    :return: the estimate, ``nan`` with a single episode
    """
    if n < 2:
        return float("nan")
    per_episode = th.zeros(n, device=log_prob.device).index_add(0, episode_index, log_prob * advantages)
    # one batched backward pass: row i of the identity selects episode i
    grads = th.autograd.grad(
        per_episode, params, grad_outputs=th.eye(n, device=log_prob.device), retain_graph=True, is_grads_batched=True
    )
    flat = th.cat([grad.reshape(n, -1) for grad in grads], dim=1)
    return (flat.var(dim=0, unbiased=True).sum() / n).item()


def critic_values(policy: REINFORCEPolicy, obs_tensor: PyTorchObs, episodes: list[Episode]) -> tuple[np.ndarray, np.ndarray]:
    """
    :param policy: the policy, with its critic ``V_phi``
    :param obs_tensor: ``s_t`` of every step of ``episodes``, flattened
    :param episodes: finished episodes
    :return: ``V_phi(s_t)`` of every step and the bootstrap value ``V(s_T)`` of every episode: ``V_phi`` of the final
        observation when the episode was truncated, 0 when it terminated
    """
    last_values = np.zeros(len(episodes))
    truncated = [i for i, episode in enumerate(episodes) if episode.truncated]
    # the critic is evaluated in eval mode (dropout, batch norm), as SB3 does during rollouts
    training = policy.training
    policy.set_training_mode(False)
    with th.no_grad():
        values = policy.predict_values(obs_tensor).cpu().numpy()
        if truncated:
            final_obs = join([add_batch_dim(episodes[i].final_observation) for i in truncated])
            # truncation is not termination: bootstrap with V(s_T) (SB3 #633)
            last_values[truncated] = policy.predict_values(obs_as_tensor(final_obs, policy.device)).cpu().numpy()  # type: ignore[arg-type]
    policy.set_training_mode(training)
    return values, last_values
