"""
Learned values against exact ones: the dynamic-programming solution of the env's ``P`` table is the oracle.

- Q-learning converges to ``Q*`` (FrozenLake-v1 4x4, deterministic and slippery).
- With the class defaults, on an env nobody tuned them for (deterministic FrozenLake8x8-v1), Q-learning's greedy
  policy is optimal from the start and SARSA's / Expected SARSA's reach the goal.
- The cliff world: Q-learning's greedy path is the optimal one along the edge, SARSA's a safer one; with
  epsilon = 0.1, SARSA's epsilon-greedy policy is (nearly) the best epsilon-greedy policy, Q-learning's is far worse
  (Sutton & Barto, example 6.6), all evaluated exactly.
- REINFORCE's averaged gradient estimate is the exact policy gradient (autograd through
  ``J(theta) = mu_0 . (I - P_pi)^-1 r_pi``), for every ``baseline`` x ``reward_to_go``, and the baselines order its
  variance.

(The FQI ground-truth test lives with FQI's tests.)
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.envs.toy_text.utils import categorical_sample
from helpers.algos import TABULAR
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import LinearSchedule

from sb3_course import REINFORCE, SARSA, ExpectedSARSA, QLearning
from sb3_course.planning import TabularMDP, epsilon_greedy_policy, policy_evaluation, value_iteration
from sb3_course.reinforce.batch import gradient_variance
from sb3_course.tabular.td import TabularAlgorithm
from sb3_course.wrappers import OneHotObservation

# ------------------------------------------------------------------------------------------ Q-learning -> Q*


def test_qlearning_converges_to_q_star_on_deterministic_frozen_lake():
    gamma = 0.9
    q_star = value_iteration(gym.make("FrozenLake-v1", is_slippery=False), gamma=gamma).q
    env = make_vec_env("FrozenLake-v1", n_envs=8, seed=0, env_kwargs=dict(is_slippery=False))
    # off-policy: a uniformly random behaviour (epsilon = 1 throughout) covers every (s, a)
    model = QLearning(
        "TabularPolicy", env, learning_rate=0.5, gamma=gamma, exploration_initial_eps=1.0, exploration_final_eps=1.0, seed=0
    )
    model.learn(20_000)
    error = np.abs(model.q_values(np.arange(16)) - q_star)
    # measured: 2.7e-10 (seed 0; seeds 1, 2: 2.9e-8, 2.1e-7)
    assert error.max() <= 0.02
    # and its greedy actions are optimal (Q* has ties: any best action will do)
    actions, _ = model.predict(np.arange(16), deterministic=True)
    np.testing.assert_allclose(q_star[np.arange(16), actions], q_star.max(axis=1))


def test_qlearning_converges_to_q_star_on_slippery_frozen_lake():
    gamma = 0.9
    mdp = TabularMDP.from_env(gym.make("FrozenLake-v1", is_slippery=True))
    q_star = value_iteration(mdp, gamma=gamma).q
    env = make_vec_env("FrozenLake-v1", n_envs=8, seed=0, env_kwargs=dict(is_slippery=True))
    # stochastic transitions: the step size decreases linearly to 0 to average the sampled targets out
    model = QLearning(
        "TabularPolicy",
        env,
        learning_rate=LinearSchedule(0.05, 0.0, 1.0),
        gamma=gamma,
        exploration_initial_eps=1.0,
        exploration_final_eps=1.0,
        seed=0,
    )
    model.learn(200_000)
    error = np.abs(model.q_values(np.arange(16)) - q_star)
    reachable = mdp.reachable_states()
    # stated tolerance, over the 11 states where the agent acts (the holes and the goal are exact: 0): max 0.08,
    # mean 0.025. Measured max / mean: 0.071 / 0.021 (seed 0, this test); seeds 1-4: 0.031 / 0.007, 0.049 / 0.010,
    # 0.030 / 0.006, 0.051 / 0.007 (the rarely visited states near the goal converge last)
    assert error[reachable].max() <= 0.08
    assert error[reachable].mean() <= 0.025
    assert error[~reachable].max() == 0.0


@pytest.mark.parametrize("algo", TABULAR)
def test_class_defaults_on_deterministic_frozen_lake_8x8(algo: type[TabularAlgorithm]) -> None:
    """
    The class defaults on an env nobody tuned them for. With greedy ties broken by index, the all-zero table made
    the agent take action 0 (left) once epsilon had decayed: V(0) = 0 after 300k steps (issue 11).
    """
    gamma = 0.9
    mdp = TabularMDP.from_env(gym.make("FrozenLake8x8-v1", is_slippery=False))
    v_star = value_iteration(mdp, gamma=gamma).v[0]
    # the goal is 14 steps from the start, the reward 1 on the last one
    assert v_star == pytest.approx(gamma**13, abs=1e-9)
    model = algo("TabularPolicy", gym.make("FrozenLake8x8-v1", is_slippery=False), gamma=gamma, seed=0)
    # measured at 50k steps: V(0) = V*(0) for the three methods on seeds 0-9 (at 30k-40k some seeds still 0)
    model.learn(50_000)
    greedy, _ = model.predict(np.arange(mdp.n_states), deterministic=True)
    value = policy_evaluation(mdp, greedy, gamma)[0]
    if algo is QLearning:
        # an optimal path from the start
        assert value == pytest.approx(v_star, abs=1e-6)
    else:
        # on-policy with epsilon = 0.05 at the end: the goal is reached (by a path that may be safer than the shortest)
        assert value > 0


# ---------------------------------------------------------------------------------------------- the cliff world

CLIFF_START, CLIFF_EPSILON = 36, 0.1


def greedy_path(model: TabularAlgorithm) -> tuple[list[int], float]:
    """The greedy policy's path in the (deterministic) cliff world, and its return (100 steps at most)."""
    env = gym.make("CliffWalking-v1")
    state, _ = env.reset(seed=0)
    path, episode_return = [state], 0.0
    for _ in range(100):
        action, _ = model.predict(state, deterministic=True)
        state, reward, terminated, _, _ = env.step(int(action))
        path.append(state)
        episode_return += float(reward)
        if terminated:
            break
    return path, episode_return


def best_epsilon_greedy_value(mdp: TabularMDP, epsilon: float) -> float:
    """Value from the start of the best epsilon-greedy policy: value iteration with the expected-SARSA backup."""
    q = np.zeros((mdp.n_states, mdp.n_actions))
    for _ in range(10_000):
        v = (1 - epsilon) * q.max(axis=1) + epsilon * q.mean(axis=1)
        q, previous = mdp.rewards + mdp.transitions @ v, q
        if np.abs(q - previous).max() < 1e-10:
            break
    return float(policy_evaluation(mdp, epsilon_greedy_policy(q, epsilon), 1.0)[CLIFF_START])


def _rows_between_start_and_goal(path: list[int]) -> set[int]:
    # rows visited in columns 1..10 (every path enters row 2 in columns 0 and 11, next to the start and the goal)
    return {state // 12 for state in path if 1 <= state % 12 <= 10}


def test_cliff_walking_qlearning_vs_sarsa():
    """Sutton & Barto's example 6.6 (constant epsilon = 0.1, undiscounted), every claim checked exactly."""
    mdp = TabularMDP.from_env("CliffWalking-v1")
    models = {}
    for algo in (QLearning, SARSA, ExpectedSARSA):
        env = make_vec_env("CliffWalking-v1", n_envs=8, seed=0)
        model = algo(
            "TabularPolicy",
            env,
            learning_rate=0.1,
            gamma=1.0,
            exploration_initial_eps=CLIFF_EPSILON,
            exploration_final_eps=CLIFF_EPSILON,
            seed=0,
        )
        models[algo.__name__] = model.learn(50_000)

    # Q-learning's greedy path is the optimal one, in the row next to the cliff all the way
    path, episode_return = greedy_path(models["QLearning"])
    assert episode_return == -13.0 == value_iteration(mdp, gamma=1.0).v[CLIFF_START]
    assert path == [36, 24, *range(25, 36), 47]
    assert _rows_between_start_and_goal(path) == {2}

    # SARSA's (and Expected SARSA's) is longer and never in the row next to the cliff between start and goal
    for name in ("SARSA", "ExpectedSARSA"):
        path, episode_return = greedy_path(models[name])
        assert path[-1] == 47, f"{name}'s greedy path does not reach the goal: {path}"
        assert episode_return in (-15.0, -17.0), (name, episode_return)
        assert 2 not in _rows_between_start_and_goal(path), (name, path)

    # online performance: the exact value of each method's epsilon-greedy (behaviour) policy
    best = best_epsilon_greedy_value(mdp, CLIFF_EPSILON)
    assert best == pytest.approx(-20.708, abs=1e-3)
    value = {
        name: policy_evaluation(mdp, epsilon_greedy_policy(model.q_values(np.arange(48)), CLIFF_EPSILON), 1.0)[CLIFF_START]
        for name, model in models.items()
    }
    # SARSA and Expected SARSA learn (nearly) the best epsilon-greedy policy (-20.71): measured -21.82 and -20.79
    # (seed 0, this test; seeds 1 and 2: -21.92 / -20.91 and -20.77 / -20.97)
    assert best - 4.0 <= value["SARSA"] <= best + 1e-9, value
    assert best - 4.0 <= value["ExpectedSARSA"] <= best + 1e-9, value
    # Q-learning's greedy path is optimal but its exploration falls off the cliff: measured -49.67 (seed 0; seeds 1
    # and 2: -49.70, -50.83)
    assert value["QLearning"] < best - 20, value


# ------------------------------------------------------------------------------- REINFORCE: the exact gradient


class ContextChainEnv(gym.Env):
    """
    A two-step episodic MDP with a toy-text ``P`` table. The first state is context 0 or 1 (probability 1/2 each),
    which sets a reward offset for the whole episode (20 or 5), so the state values differ; actions change the
    rewards by a few units and whether the second step happens.

    - context ``c`` in {0, 1}: action 0 goes to ``c + 2`` with reward ``offset + 1``; action 1 goes to ``c + 2`` or
      ends the episode (probability 1/2 each), reward ``offset``
    - second step ``c + 2``: action 0 ends with reward ``offset + 2`` or ``offset - 2`` (1/2 each), action 1 ends with
      reward ``offset + 0.5``
    """

    def __init__(self) -> None:
        self.observation_space = spaces.Discrete(5)
        self.action_space = spaces.Discrete(2)
        end = 4
        self.P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {
            s: {a: [(1.0, s, 0.0, True)] for a in range(2)} for s in range(5)
        }
        for context, offset in ((0, 20.0), (1, 5.0)):
            self.P[context][0] = [(1.0, context + 2, offset + 1.0, False)]
            self.P[context][1] = [(0.5, context + 2, offset, False), (0.5, end, offset, True)]
            self.P[context + 2][0] = [(0.5, end, offset + 2.0, True), (0.5, end, offset - 2.0, True)]
            self.P[context + 2][1] = [(1.0, end, offset + 0.5, True)]
        self.initial_state_distrib = np.array([0.5, 0.5, 0.0, 0.0, 0.0])
        self.s = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = int(categorical_sample(self.initial_state_distrib, self.np_random))
        return self.s, {}

    def step(self, action: int):
        transitions = self.P[self.s][int(action)]
        probability, self.s, reward, terminated = transitions[categorical_sample([t[0] for t in transitions], self.np_random)]
        return self.s, reward, terminated, False, {"prob": probability}


def exact_policy_gradient(model: REINFORCE, mdp: TabularMDP) -> tuple[float, th.Tensor]:
    """
    ``J(theta) = mu_0 . V^pi`` with ``V^pi = (I - P_pi)^-1 r_pi`` (gamma = 1, the MDP is episodic), differentiated by
    autograd with respect to the policy's own parameters (the logits of a one-hot state: a table).

    With gamma = 1 REINFORCE's estimator ``sum_t grad log pi(a_t|s_t) Psi_t`` needs no ``gamma^t`` factor.
    """
    one_hot = th.eye(mdp.n_states)
    probs = model.policy.get_distribution(one_hot).distribution.probs  # type: ignore[union-attr]
    transitions = th.as_tensor(mdp.transitions, dtype=th.float32)
    p_pi = th.einsum("sa,sat->st", probs, transitions)
    r_pi = (probs * th.as_tensor(mdp.rewards, dtype=th.float32)).sum(dim=1)
    v_pi = th.linalg.solve(th.eye(mdp.n_states) - p_pi, r_pi)
    objective = th.as_tensor(mdp.initial_distribution, dtype=th.float32) @ v_pi
    grads = th.autograd.grad(objective, model.policy.actor_parameters())
    return objective.item(), th.cat([grad.flatten() for grad in grads]).double()


def sampled_gradients(baseline: str, reward_to_go: bool, total_timesteps: int) -> dict[str, Any]:
    """
    Run REINFORCE with its policy frozen: each update computes the batch (``make_batch``: returns, baselines,
    advantages, the critic and the moving average updated as usual) and records the per-episode gradients
    ``g_i = sum_t grad log pi(a_t|s_t) A_t`` instead of stepping the policy.
    """
    env = make_vec_env(lambda: OneHotObservation(ContextChainEnv()), n_envs=8, seed=0)
    model = REINFORCE(
        "MlpPolicy",
        env,
        n_episodes=16,
        gamma=1.0,
        baseline=baseline,
        reward_to_go=reward_to_go,
        normalize_advantage=False,
        vf_learning_rate=0.1,
        n_value_epochs=5,
        # no hidden layer, no orthogonal init: the logits are a linear function of the one-hot state
        policy_kwargs=dict(net_arch=[], ortho_init=False),
        seed=0,
        device="cpu",
    )
    action_net = model.policy.action_net
    assert isinstance(action_net, th.nn.Linear)
    with th.no_grad():
        action_net.weight.copy_(0.5 * th.randn(action_net.weight.shape, generator=th.Generator().manual_seed(123)))
        action_net.bias.zero_()
    per_episode: list[th.Tensor] = []
    logged_variances: list[float] = []
    wrong: list[th.Tensor] = []
    returns: list[float] = []
    params = model.policy.actor_parameters()

    def frozen_train() -> None:
        episodes = model.rollout_buffer.pop_finished()
        batch = model.make_batch(episodes)
        log_prob, _ = model.policy.evaluate_actions(batch.observations, batch.actions)
        n = len(episodes)
        sums = th.zeros(n).index_add(0, batch.episode_index, log_prob * batch.advantages)
        grads = th.autograd.grad(sums, params, grad_outputs=th.eye(n), is_grads_batched=True, retain_graph=True)
        per_episode.append(th.cat([grad.reshape(n, -1) for grad in grads], dim=1).double())
        logged_variances.append(gradient_variance(log_prob, batch.advantages, batch.episode_index, n, params))
        # negative control: the immediate reward instead of the return (a biased estimator)
        rewards = th.as_tensor(np.concatenate([episode.rewards for episode in episodes]))
        biased = th.autograd.grad((log_prob * rewards).sum(), params, retain_graph=True)
        wrong.append(th.cat([grad.flatten() for grad in biased]).double())
        returns.extend(float(episode.rewards.sum()) for episode in episodes)
        if model.baseline == "value":
            model._fit_value(batch.observations, batch.value_targets)

    model.train = frozen_train  # type: ignore[method-assign]
    model.learn(total_timesteps)
    return dict(model=model, per_episode=per_episode, logged=logged_variances, wrong=wrong, returns=returns)


def angle(u: th.Tensor, v: th.Tensor) -> float:
    return float(np.degrees(np.arccos(np.clip((u @ v / (u.norm() * v.norm())).item(), -1.0, 1.0))))


def test_reinforce_estimates_the_exact_policy_gradient() -> None:
    """
    For every ``baseline`` x ``reward_to_go``: the average of the sampled gradients is within 5 degrees of the exact
    one, and the variance of the estimator is ordered none > mean > value.
    """
    mdp = TabularMDP.from_env(ContextChainEnv())
    variance: dict[tuple[str, bool], float] = {}
    for reward_to_go in (True, False):
        for baseline in ("none", "mean", "value"):
            setting = f"baseline={baseline}, reward_to_go={reward_to_go}"
            run = sampled_gradients(baseline, reward_to_go, total_timesteps=10_000)
            objective, exact = exact_policy_gradient(run["model"], mdp)
            # the first quarter is left out: the critic and the moving average are still learning there
            per_episode = th.cat(run["per_episode"])
            kept = per_episode[len(per_episode) // 4 :]
            assert len(kept) > 3000, setting
            # measured (seed 0, ~4200 episodes kept): 0.08 to 1.7 degrees
            assert angle(kept.mean(dim=0), exact) < 5.0, (setting, angle(kept.mean(dim=0), exact))
            # the exact J is the mean sampled return (all episodes, within 4 standard errors)
            returns = np.array(run["returns"])
            assert abs(returns.mean() - objective) < 4 * returns.std() / np.sqrt(len(returns)), setting
            # negative control: a biased estimator (immediate rewards) is far off (measured 17.6 to 20.0 degrees)
            assert angle(th.stack(run["wrong"]).sum(dim=0), exact) > 10.0, setting
            # variance of one episode's gradient g_i: the trace of its covariance
            variance[baseline, reward_to_go] = kept.var(dim=0).sum().item()
            # REINFORCE's logged train/grad_var is the variance of its batch estimator: that variance / N
            sizes = np.array([len(g) for g in run["per_episode"]])
            logged = np.array(run["logged"])
            tail = slice(len(sizes) // 4, None)
            assert np.mean(logged[tail] * sizes[tail]) == pytest.approx(variance[baseline, reward_to_go], rel=0.15), setting
    for reward_to_go in (True, False):
        none, mean, value = (variance[baseline, reward_to_go] for baseline in ("none", "mean", "value"))
        # measured, reward_to_go=True: none 889, mean 304, value 36; reward_to_go=False: 1385, 383, 49
        assert none > 2 * mean > 4 * value, (reward_to_go, none, mean, value)
