"""Monte-Carlo returns of complete episodes, as written on the policy-gradient slides."""

import numpy as np
from scipy.signal import lfilter


def discount_cumsum(x: np.ndarray, gamma: float) -> np.ndarray:
    """
    Discounted cumulative sum from each index to the end: ``y[t] = sum_{k >= t} gamma^(k - t) x[k]``.

    Computed as a linear filter run backwards in time (no Python loop over steps).

    :param x: 1-D array of per-step values
    :param gamma: discount factor
    :return: array of the same length as ``x``
    """
    return lfilter([1.0], [1.0, -float(gamma)], x[::-1], axis=0)[::-1]


def monte_carlo_returns(rewards: np.ndarray, gamma: float, reward_to_go: bool, last_value: float = 0.0) -> np.ndarray:
    """
    The return estimate that multiplies ``grad log pi(a_t|s_t)`` at every step of one episode of length ``T``.

    * ``reward_to_go=True``: ``G_t = sum_{t' = t}^{T-1} gamma^(t' - t) r_t' + gamma^(T - t) V(s_T)``
    * ``reward_to_go=False``: the whole-trajectory return, the same for every step,
      ``R(tau) = sum_{t = 0}^{T-1} gamma^t r_t + gamma^T V(s_T)``

    ``last_value`` is ``V(s_T)``: it must be 0 when the episode really ended (``terminated``), and the critic's
    estimate of the final observation when it was cut off by a time limit (``truncated``); without a critic a
    truncated episode is treated as if it had ended there (``last_value=0``).

    :param rewards: rewards ``r_0 .. r_{T-1}`` of the episode
    :param gamma: discount factor
    :param reward_to_go: use the reward-to-go ``G_t`` instead of ``R(tau)``
    :param last_value: bootstrap value ``V(s_T)`` of the observation after the last step
    :return: array of length ``T``
    """
    # the bootstrap value enters as one extra reward after the last step, then is dropped
    extended = np.append(np.asarray(rewards, dtype=np.float64), last_value)
    returns = discount_cumsum(extended, gamma)[:-1]
    if reward_to_go:
        return returns
    return np.full_like(returns, returns[0])
