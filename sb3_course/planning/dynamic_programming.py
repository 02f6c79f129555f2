"""
Exact dynamic programming on a :class:`~sb3_course.planning.mdp.TabularMDP`: policy evaluation, value iteration
and policy iteration (Sutton & Barto, *Reinforcement Learning: An Introduction*, 2nd ed., chapter 4).

Every sweep is one vectorised operation over all states (``transitions @ v``), no Python loop over states.
"""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sb3_course.planning.mdp import TabularMDP

MDPLike = gym.Env | str | TabularMDP


@dataclass(frozen=True)
class PlanningResult:
    """
    The solution of an MDP.

    :param v: optimal state values ``V*(s)``, ``(n_states,)``
    :param q: optimal action values ``Q*(s, a)``, ``(n_states, n_actions)``
    :param policy: a greedy (optimal) action per state, ``(n_states,)``
    :param n_iterations: number of sweeps (value iteration) or of policy evaluations (policy iteration)
    """

    v: np.ndarray
    q: np.ndarray
    policy: np.ndarray
    n_iterations: int


def _as_mdp(env: MDPLike) -> TabularMDP:
    return env if isinstance(env, TabularMDP) else TabularMDP.from_env(env)


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"Invalid gamma={gamma!r}: expected a float in [0, 1]")


def q_from_v(mdp: TabularMDP, v: np.ndarray, gamma: float) -> np.ndarray:
    """
    One-step look-ahead: ``Q(s, a) = r(s, a) + gamma * sum_s' P(s', not terminated | s, a) V(s')``.

    :return: ``(n_states, n_actions)``
    """
    return mdp.rewards + gamma * (mdp.transitions @ v)


def policy_evaluation(env: MDPLike, policy: np.ndarray, gamma: float) -> np.ndarray:
    """
    Exact ``V^pi``, the solution of the Bellman expectation equation ``(I - gamma P_pi) V = r_pi``.

    :param env: an env with a toy-text ``P`` table (or an env id, or a :class:`TabularMDP`)
    :param policy: a deterministic policy (an action per state, ``(n_states,)``) or a stochastic one
        (``pi(a|s)``, ``(n_states, n_actions)``)
    :param gamma: discount factor; with ``gamma=1`` the policy must end every episode with probability 1
    :return: ``V^pi``, ``(n_states,)``
    """
    mdp = _as_mdp(env)
    _check_gamma(gamma)
    policy = np.asarray(policy)
    if policy.ndim == 1:
        policy = np.eye(mdp.n_actions)[policy]
    transitions_pi = np.einsum("sa,sat->st", policy, mdp.transitions)
    rewards_pi = (policy * mdp.rewards).sum(axis=1)
    try:
        return np.linalg.solve(np.eye(mdp.n_states) - gamma * transitions_pi, rewards_pi)
    except np.linalg.LinAlgError as error:
        raise ValueError(
            f"The value of this policy on {mdp.name} is not defined with gamma={gamma}: it never ends the episode "
            "from some state (I - gamma P_pi is singular); use gamma < 1"
        ) from error


def value_iteration(env: MDPLike, gamma: float = 0.99, tol: float = 1e-10, max_iterations: int = 100_000) -> PlanningResult:
    """
    Value iteration: ``V_{k+1}(s) = max_a [r(s, a) + gamma sum_s' P(s'|s, a) V_k(s')]`` from ``V_0 = 0``, until
    ``max_s |V_{k+1}(s) - V_k(s)| < tol`` (then ``|V_k - V*| <= tol * gamma / (1 - gamma)`` for ``gamma < 1``).

    :param env: an env with a toy-text ``P`` table (or an env id, or a :class:`TabularMDP`)
    :param gamma: discount factor; ``gamma=1`` converges on episodic MDPs where every policy that never ends
        the episode has value minus infinity (GridWorld, CliffWalking), or where rewards are non-negative (FrozenLake)
    :param tol: stopping threshold on the largest change of a state value in one sweep
    :param max_iterations: give up (``RuntimeError``) after this many sweeps
    :return: ``V*``, ``Q*`` and a greedy policy
    """
    mdp = _as_mdp(env)
    _check_gamma(gamma)
    v = np.zeros(mdp.n_states)
    for iteration in range(1, max_iterations + 1):
        # one Bellman optimality backup of every state at once
        v_new = q_from_v(mdp, v, gamma).max(axis=1)
        delta = np.abs(v_new - v).max()
        v = v_new
        if delta < tol:
            q = q_from_v(mdp, v, gamma)
            return PlanningResult(v=q.max(axis=1), q=q, policy=q.argmax(axis=1), n_iterations=iteration)
    raise RuntimeError(f"Value iteration on {mdp.name} did not converge in {max_iterations} sweeps (gamma={gamma}, tol={tol})")


def policy_iteration(env: MDPLike, gamma: float = 0.99, max_iterations: int = 10_000) -> PlanningResult:
    """
    Policy iteration: exact evaluation ``V^pi = (I - gamma P_pi)^{-1} r_pi``, then greedy improvement
    ``pi'(s) = argmax_a Q^pi(s, a)``, until the policy is stable. It starts from the equiprobable random policy
    (as Sutton & Barto's example 4.1); an improvement keeps the current action when it is among the best
    (ties would otherwise make it cycle between equally good policies).

    :param env: an env with a toy-text ``P`` table (or an env id, or a :class:`TabularMDP`)
    :param gamma: discount factor; with ``gamma=1`` every policy met must end the episode with probability 1
        (true on GridWorld and CliffWalking, not on FrozenLake: use ``gamma < 1`` there)
    :param max_iterations: give up (``RuntimeError``) after this many improvements
    :return: ``V*``, ``Q*`` and the final (optimal) policy
    """
    mdp = _as_mdp(env)
    _check_gamma(gamma)
    stochastic = np.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
    q = q_from_v(mdp, policy_evaluation(mdp, stochastic, gamma), gamma)
    policy = q.argmax(axis=1)
    states = np.arange(mdp.n_states)
    for iteration in range(2, max_iterations + 2):
        q = q_from_v(mdp, policy_evaluation(mdp, policy, gamma), gamma)
        best = q.max(axis=1)
        # keep the current action where it is (up to rounding) as good as the best one
        keep = q[states, policy] >= best - 1e-12 * np.maximum(1.0, np.abs(best))
        new_policy = np.where(keep, policy, q.argmax(axis=1))
        if (new_policy == policy).all():
            return PlanningResult(v=q[states, policy], q=q, policy=policy, n_iterations=iteration)
        policy = new_policy
    raise RuntimeError(f"Policy iteration on {mdp.name} did not converge in {max_iterations} improvements (gamma={gamma})")


def epsilon_greedy_policy(q: np.ndarray, epsilon: float) -> np.ndarray:
    """
    :param q: ``Q(s, .)`` of every state, ``(n_states, n_actions)``
    :param epsilon: probability of a uniformly random action
    :return: ``pi(a|s)`` of epsilon-greedy in ``q`` as the tabular methods act: the greedy share ``1 - epsilon`` split
        among the maximisers (ties broken at random), for :func:`policy_evaluation`
    """
    best = q == q.max(axis=1, keepdims=True)
    return epsilon / q.shape[1] + (1.0 - epsilon) * best / best.sum(axis=1, keepdims=True)
