"""Fitted Q Evaluation: the value of a fixed policy from a fixed dataset, no env stepped (see docs/algorithms/fqe.md)."""

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from scipy import stats
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import LinearSchedule, get_device, obs_as_tensor, set_random_seed, update_learning_rate
from stable_baselines3.dqn.policies import QNetwork
from torch.nn import functional as F

from sb3_course.common.checks import (
    is_positive_int,
    require,
    require_bool,
    require_choice,
    require_float,
    require_int,
    require_lr,
    require_seed,
)
from sb3_course.common.ensemble import EnsembleCritic, EnsembleQNetwork, critic_values
from sb3_course.common.obs import Observation, first_array, map_obs, take
from sb3_course.common.optim import fused_by_default
from sb3_course.common.safe_load import safe_load
from sb3_course.common.spaces import UnsupportedSpaceError
from sb3_course.common.targets import TensorObs, frozen_targets
from sb3_course.common.transitions import Transitions, check_loss, check_targets, sample_minibatches
from sb3_course.offline.datasets import load_dataset

__all__ = ["FQE", "FQEResult", "episode_starts", "mean_with_ci"]

LOSSES = ("mse", "huber")
# n_iterations=None: this many horizons 1 / (1 - gamma) of backups (500 iterations with gamma=0.99)
HORIZONS = 5


@dataclass
class FQEResult:
    """The FQE estimate of ``V^pi`` averaged over the dataset's initial states."""

    #: mean of ``V^pi(s_0)`` over the episodes of the dataset
    value: float
    #: bootstrap confidence interval of the mean, over episodes
    ci: tuple[float, float]
    #: number of episodes (initial states) averaged
    n_episodes: int


def episode_starts(buffer: ReplayBuffer) -> np.ndarray:
    """
    :param buffer: a replay buffer of shape (steps, n_envs, ...)
    :return: the flat indices (as in :class:`Transitions`) of the first transition of each episode: the oldest one
        of each env, and each one after a done or a timeout (a Minari dataset: the first step of each episode)
    """
    size = buffer.size()
    ended = (buffer.dones[:size] > 0) | (buffer.timeouts[:size] > 0)
    # a transition starts an episode when the one before it, in the same env, ended one
    starts = np.roll(ended, 1, axis=0)
    starts[buffer.pos if buffer.full else 0] = True  # the oldest transition of each env
    return np.flatnonzero(starts.reshape(-1))


def mean_with_ci(values: np.ndarray, seed: int | None = None, level: float = 0.95) -> tuple[float, tuple[float, float]]:
    """:return: the mean of ``values`` and its percentile-bootstrap confidence interval"""
    values = np.asarray(values, dtype=np.float64)
    value = float(values.mean())
    if len(values) < 2 or np.all(values == values[0]):
        return value, (value, value)
    bootstrap = stats.bootstrap(
        (values,), np.mean, confidence_level=level, method="percentile", random_state=np.random.default_rng(seed)
    )
    ci = bootstrap.confidence_interval
    return value, (float(ci.low), float(ci.high))


def _batch(obs: Observation, space: spaces.Space) -> Observation:
    """Observations as ``model.predict`` takes a batch of them (``(batch, *shape)``; a ``Discrete`` one: ``(batch,)``)."""
    if isinstance(space, spaces.Dict):
        return {key: _batch(obs[key], subspace) for key, subspace in space.spaces.items()}  # type: ignore[index, misc]
    array = np.asarray(obs)
    return array.reshape(len(array), *(space.shape or ()))


class FQE:
    """
    Fitted Q Evaluation (FQE; Le, Voloshin & Yue 2019): FQI's machinery with the max replaced by the evaluated policy.
    ``n_iterations`` (K) times, the targets ``y_i = r_i + gamma (1 - terminated_i) E_{a' ~ pi(.|s'_i)} Q(s'_i, a')``
    of the current iterate are computed once for the whole dataset and frozen, and ``gradient_steps`` (S) minibatch
    steps regress the Q-network (warm-started from the previous iterate) on them; over the iterations the learning
    rate decays and the minibatches grow, so that the regression's noise, which a constant step size leaves in every
    iterate, fades out by the last one. The fixed point is ``Q^pi``, so a dataset recorded by any policy ranks
    candidate policies without running them. Discrete actions: the expectation is over the policy's own probabilities
    (a stochastic policy is evaluated as the policy it is; a value-based model's greedy policy is deterministic); Box
    actions: its deterministic action, or the mean over sampled ones.

    :param model: the policy to evaluate: any SB3-family model, or the path of its saved zip (loaded without
        un-pickling, see ``sb3_course.safe_load``; ``algo`` names its algorithm when the zip cannot tell)
    :param dataset: a replay buffer, a local Minari dataset id, or a saved buffer's path (see
        ``sb3_course.offline.load_dataset``)
    :param gamma: discount factor
    :param n_iterations: K, frozen-target iterations; None: ``round(5 / (1 - gamma))``, five horizons of backups (500
        with ``gamma=0.99``), so that the bias ``gamma^K Q`` left from the initial Q-network is under 1%
    :param gradient_steps: S, minibatch steps per iteration
    :param batch_size: transitions per minibatch at the first iteration
    :param final_batch_size: transitions per minibatch at the last iteration: the batch grows linearly from
        ``batch_size`` over the iterations, and with the decaying learning rate the regression's noise fades out
        where it stays in the estimate, in the last iterations; None: ``batch_size`` throughout
    :param learning_rate: Adam's learning rate: a float is the first iteration's, decayed linearly over the iterations
        (``learning_rate * (1 - k / K)`` at iteration ``k``); a schedule (a function of the progress remaining, 1 at
        the first iteration, as SB3's) is used as it is, e.g. ``stable_baselines3.common.utils.ConstantSchedule``
    :param net_arch: hidden layers of the Q-network; None: ``[64, 64]`` for Discrete actions (SB3's DQN), ``[256,
        256]`` for Box actions (SB3's SAC)
    :param n_critics: Q-networks fitted to the same targets, the estimate being their minimum (a pessimistic one), in
        one batched pass as FQI's (``sb3_course.common.ensemble``); 1: one Q-network
    :param loss: ``"mse"`` (the regression of the paper) or ``"huber"``
    :param max_grad_norm: gradient clipping
    :param deterministic: Discrete actions: evaluate the model's greedy action (``predict(deterministic=True)``)
        even when it has action probabilities
    :param epsilon: Discrete actions: evaluate the epsilon-greedy mix ``(1 - epsilon) pi + epsilon uniform``
    :param n_action_samples: Box actions: 0 evaluates the deterministic action, ``n`` averages ``Q`` over ``n``
        sampled ones
    :param target_batch_size: chunk size of the target computation
    :param algo: the algorithm of a saved ``model`` (e.g. ``"ppo"``)
    :param allow_pickle: read a ``.pkl`` dataset, which un-pickles (runs) it: only for a file you trust
    :param seed: seed of the Q-network, the minibatches and the bootstrap
    :param device: device of the Q-network (and of a loaded model)
    """

    def __init__(
        self,
        model: BaseAlgorithm | str | Path,
        dataset: ReplayBuffer | str | Path,
        gamma: float = 0.99,
        n_iterations: int | None = None,
        gradient_steps: int = 50,
        batch_size: int = 256,
        final_batch_size: int | None = 1024,
        learning_rate: float | Schedule = 1e-3,
        net_arch: list[int] | None = None,
        n_critics: int = 1,
        loss: str = "mse",
        max_grad_norm: float = 10.0,
        deterministic: bool = False,
        epsilon: float = 0.0,
        n_action_samples: int = 0,
        target_batch_size: int = 4096,
        algo: str | None = None,
        allow_pickle: bool = False,
        seed: int | None = None,
        device: th.device | str = "auto",
    ):
        self.gamma, self.gradient_steps = gamma, gradient_steps
        self.batch_size, self.final_batch_size = batch_size, final_batch_size
        self.learning_rate, self.loss, self.max_grad_norm = learning_rate, loss, max_grad_norm
        self.epsilon, self.n_action_samples, self.target_batch_size = epsilon, n_action_samples, target_batch_size
        self.deterministic, self.allow_pickle, self.seed, self.algo = deterministic, allow_pickle, seed, algo
        self.n_critics = n_critics
        self._check_arguments(net_arch, n_iterations)
        self.n_iterations = round(HORIZONS / (1.0 - gamma)) if n_iterations is None else n_iterations
        # a float: decayed linearly over the iterations (the schedule of progress remaining 1 -> 0)
        self.lr_schedule: Schedule = learning_rate if callable(learning_rate) else LinearSchedule(learning_rate, 0.0, 1.0)
        self.device = get_device(device)
        self.model = model if isinstance(model, BaseAlgorithm) else safe_load(model, device=self.device, algo=algo)
        self.observation_space, self.action_space = self.model.observation_space, self.model.action_space
        if not isinstance(self.action_space, spaces.Discrete | spaces.Box):
            raise UnsupportedSpaceError(f"FQE evaluates policies with Discrete or Box actions, not {self.action_space}")
        default_arch = [64, 64] if isinstance(self.action_space, spaces.Discrete) else [256, 256]
        self.net_arch = default_arch if net_arch is None else net_arch
        self.buffer = load_dataset(dataset, self.observation_space, self.action_space, "cpu", allow_pickle=allow_pickle)
        self.data = Transitions.from_replay_buffer(self.buffer)
        self.data.check_finite()  # a NaN / inf in the dataset stops FQE before the fit
        self.starts = episode_starts(self.buffer)
        if seed is not None:
            set_random_seed(seed, using_cuda=self.device.type == "cuda")
        self.q_net = self._make_q_net()
        self.optimizer = th.optim.Adam(
            self.q_net.parameters(), lr=self.lr_schedule(1.0), **fused_by_default(th.optim.Adam, None)
        )
        self.result: FQEResult | None = None

    def _check_arguments(self, net_arch: list[int] | None, n_iterations: int | None) -> None:
        require_float(self, "gamma", 0.0, 1.0, noun="discount factor")
        for name in ("gradient_steps", "batch_size", "target_batch_size"):
            require_int(self, name, 1)
        require_int(dict(n_iterations=n_iterations), "n_iterations", 1, allow_none=True)
        require_int(self, "final_batch_size", 1, allow_none=True)
        require_int(self, "n_critics", 1)
        if n_iterations is None and self.gamma == 1.0:
            raise ValueError(
                "Invalid n_iterations=None with gamma=1.0: the number of iterations follows the horizon "
                "1 / (1 - gamma), infinite here; give n_iterations (an integer >= 1)"
            )
        require_lr(self, "learning_rate")
        require_choice(self, "loss", LOSSES)
        require_float(self, "max_grad_norm", 0.0, low_open=True, allow_inf=True)
        require_float(self, "epsilon", 0.0, 1.0, noun="probability")
        # 0: the deterministic action, n: a number of sampled ones
        require_int(self, "n_action_samples", 0)
        for name in ("deterministic", "allow_pickle"):
            require_bool(self, name)
        require_seed(self)
        require(self, self.algo is None or isinstance(self.algo, str), "algo", "None or an algorithm's name, e.g. 'ppo'")
        valid_arch = net_arch is None or (isinstance(net_arch, list) and all(is_positive_int(n) for n in net_arch))
        require(dict(net_arch=net_arch), valid_arch, "net_arch", "None or a list of integers >= 1")

    # ---- the Q-network ----------------------------------------------------------------------------------------------

    def _make_extractor(self) -> BaseFeaturesExtractor:
        if isinstance(self.observation_space, spaces.Dict):
            return CombinedExtractor(self.observation_space)
        if is_image_space(self.observation_space):
            return NatureCNN(self.observation_space)  # type: ignore[arg-type]
        return FlattenExtractor(self.observation_space)

    def _make_q_net(self) -> QNetwork | EnsembleQNetwork | ContinuousCritic | EnsembleCritic:
        if isinstance(self.action_space, spaces.Discrete):
            net_args: list[dict[str, Any]] = []
            for _ in range(self.n_critics):
                extractor = self._make_extractor()
                space = dict(observation_space=self.observation_space, action_space=self.action_space)
                net_args.append(dict(space, features_extractor=extractor, features_dim=extractor.features_dim))
            if self.n_critics == 1:
                return QNetwork(**net_args[0], net_arch=self.net_arch).to(self.device)
            return EnsembleQNetwork([dict(args, net_arch=self.net_arch) for args in net_args]).to(self.device)
        assert isinstance(self.action_space, spaces.Box)
        extractor = self._make_extractor()
        critic = ContinuousCritic(
            self.observation_space,
            self.action_space,
            self.net_arch,
            extractor,
            extractor.features_dim,
            n_critics=self.n_critics,
            share_features_extractor=False,
        )
        return (critic if self.n_critics == 1 else EnsembleCritic(critic)).to(self.device)

    def _to_tensor(self, obs: Observation) -> th.Tensor | dict[str, th.Tensor]:
        return obs_as_tensor(obs, self.device)  # type: ignore[arg-type]

    def _critic_values(self, obs: th.Tensor | dict[str, th.Tensor], actions: th.Tensor) -> th.Tensor:
        """
        Every Q-network's ``Q_j(s_i, a_i)``, shape (batch, n_critics), the actions as the buffer stores them (Discrete:
        the env's integers; Box: in [-1, 1]).
        """
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long() - int(self.action_space.start)
        return critic_values(self.q_net, obs, actions)

    def _q(self, obs: th.Tensor | dict[str, th.Tensor], actions: th.Tensor) -> th.Tensor:
        """``Q(s_i, a_i)`` (the minimum over the Q-networks), shape (batch,)"""
        return self._critic_values(obs, actions).min(dim=1).values

    # ---- the evaluated policy ---------------------------------------------------------------------------------------

    def policy_of(self, observations: Observation) -> np.ndarray:
        """
        :param observations: a batch of observations as the env returns them
        :return: Discrete actions: ``pi(.|s_i)``, ``(batch, n_actions)``; Box actions: the policy's actions scaled to
            ``[-1, 1]``, ``(batch, n_samples, *action_shape)`` (one sample: its deterministic action)
        """
        obs = _batch(observations, self.observation_space)
        policy = self.model.policy
        if isinstance(self.action_space, spaces.Box):
            n_samples = max(1, self.n_action_samples)
            actions = [self.model.predict(obs, deterministic=self.n_action_samples == 0)[0] for _ in range(n_samples)]
            low, high = self.action_space.low, self.action_space.high
            # scaled to [-1, 1] as SB3's buffers store them
            return np.stack([2.0 * (np.asarray(a) - low) / (high - low) - 1.0 for a in actions], axis=1).astype(np.float32)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        if hasattr(policy, "get_distribution") and not self.deterministic:
            with th.no_grad():
                distribution = policy.get_distribution(policy.obs_to_tensor(obs)[0])  # type: ignore[operator]
                probs = distribution.distribution.probs.cpu().numpy().astype(np.float64)
        else:
            # a value-based model (DQN, QR-DQN, FQI, tabular), or deterministic=True: the greedy action
            greedy = np.asarray(self.model.predict(obs, deterministic=True)[0]).reshape(-1).astype(np.int64)
            probs = np.eye(n_actions)[greedy - int(self.action_space.start)]  # type: ignore[attr-defined]
        # the epsilon-greedy mix, when asked
        return ((1.0 - self.epsilon) * probs + self.epsilon / n_actions).astype(np.float32)

    def _expected_q(self, obs: th.Tensor | dict[str, th.Tensor], policy: th.Tensor) -> th.Tensor:
        """``E_{a ~ pi(.|s_i)} Q(s_i, a)`` for the output of :meth:`policy_of` (as a tensor)."""
        if isinstance(self.q_net, ContinuousCritic | EnsembleCritic):
            q = [self._q(obs, policy[:, j]) for j in range(policy.shape[1])]
            return th.stack(q, dim=1).mean(dim=1)
        return (self.q_net(obs) * policy).sum(dim=1)

    # ---- the fit ----------------------------------------------------------------------------------------------------

    def compute_targets(self, next_policy: np.ndarray) -> th.Tensor:
        """
        :param next_policy: :meth:`policy_of` the dataset's next observations
        :return: ``y_i = r_i + gamma (1 - terminated_i) E_{a' ~ pi(.|s'_i)} Q(s'_i, a')`` of the current iterate
            for the whole dataset (the policy's Bellman expectation operator), shape (len(data),), on the device
        """
        self.q_net.set_training_mode(False)

        def expected_q(next_obs: TensorObs, rows: slice) -> th.Tensor:
            return self._expected_q(next_obs, th.as_tensor(next_policy[rows], device=self.device))

        return frozen_targets(self.data, expected_q, self.gamma, self.target_batch_size, self._to_tensor, self.device)

    def _policy_in_chunks(self, observations: Observation) -> np.ndarray:
        n = len(first_array(observations))
        chunk = self.target_batch_size
        return np.concatenate([self.policy_of(take(observations, slice(i, i + chunk))) for i in range(0, n, chunk)])

    def batch_size_at(self, iteration: int) -> int:
        """:return: the minibatch size of iteration ``iteration`` (0-based): from ``batch_size`` to ``final_batch_size``"""
        if self.final_batch_size is None or self.n_iterations == 1:
            return self.batch_size
        return round(self.batch_size + (self.final_batch_size - self.batch_size) * iteration / (self.n_iterations - 1))

    def fit(self) -> FQEResult:
        """
        K frozen-target iterations of S regression steps each, the learning rate decaying and the batch growing.

        :return: the estimate of ``V^pi`` averaged over the dataset's initial states, with its bootstrap CI
        """
        # pi(.|s'_i) once: the policy is fixed
        next_policy = self._policy_in_chunks(self.data.next_observations)
        for iteration in range(self.n_iterations):
            update_learning_rate(self.optimizer, self.lr_schedule(1.0 - iteration / self.n_iterations))
            targets = self.compute_targets(next_policy)
            check_targets(targets, when := f"FQE iteration {iteration}")  # one device sync per iteration
            self.regress(targets, self.batch_size_at(iteration), when)
        self.q_net.set_training_mode(False)
        self.result = self._initial_state_value()
        return self.result

    def regress(self, targets: th.Tensor, batch_size: int, when: str) -> None:
        """
        One iteration's regression: ``gradient_steps`` minibatch steps from the current Q-network (warm start).

        :param targets: the frozen targets of the whole dataset
        :param batch_size: transitions per minibatch
        :param when: which iteration (for the error of a NaN loss)
        """
        loss_fn = F.smooth_l1_loss if self.loss == "huber" else F.mse_loss
        self.q_net.set_training_mode(True)
        for obs, actions, target_q in sample_minibatches(self.data, targets, batch_size, self.gradient_steps, self._to_tensor):
            # one step towards argmin_phi sum_i loss(Q_phi(s_i, a_i), y_i)
            values = self._critic_values(obs, actions)
            # the sum of the Q-networks' losses as one reduction (n_critics x the mean over all)
            loss = loss_fn(values, target_q.unsqueeze(1).expand_as(values)) * self.n_critics
            self.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.q_net.parameters(), self.max_grad_norm)
            self.optimizer.step()
        check_loss(loss.item(), when)  # the last loss: a NaN one makes every later one NaN

    def state_values(self, observations: Observation) -> np.ndarray:
        """:return: ``V^pi(s_i) = E_{a ~ pi(.|s_i)} Q^pi(s_i, a)`` of the fitted Q, shape ``(batch,)``"""
        policy = self._policy_in_chunks(observations)
        with th.no_grad():
            return self._expected_q(self._to_tensor(observations), th.as_tensor(policy, device=self.device)).cpu().numpy()

    def _initial_state_value(self) -> FQEResult:
        values = self.state_values(take(self.data.observations, self.starts))
        value, ci = mean_with_ci(values, self.seed)
        return FQEResult(value, ci, len(values))

    def q_values(self, observations: Observation, actions: np.ndarray) -> np.ndarray:
        """
        :param observations: a batch of observations as the env returns them
        :param actions: the actions as the env receives them (Box: in its bounds; Discrete: its integers)
        :return: the fitted ``Q^pi(s_i, a_i)``, shape ``(batch,)``
        """
        actions = np.asarray(actions)
        if isinstance(self.action_space, spaces.Box):
            low, high = self.action_space.low, self.action_space.high
            actions = (2.0 * (actions.reshape(-1, *self.action_space.shape) - low) / (high - low) - 1.0).astype(np.float32)
        obs = map_obs(np.asarray, observations)
        with th.no_grad():
            return self._q(self._to_tensor(obs), th.as_tensor(actions, device=self.device)).cpu().numpy()

    #: the value-estimate protocol (``sb3_course.common.value_estimates.ActionValueModel``)
    action_value = q_values

    def __repr__(self) -> str:
        return f"FQE({type(self.model).__name__}, {len(self.data)} transitions, {len(self.starts)} episodes)"
