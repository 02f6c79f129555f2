"""
Fitted Q-Iteration with neural regressors, online and fully offline, with CEM for continuous actions.

Ernst, Geurts & Wehenkel (2005), "Tree-Based Batch Mode Reinforcement Learning": https://jmlr.org/papers/v6/ernst05a.html
Riedmiller (2005), "Neural Fitted Q Iteration"; Kalashnikov et al. (2018), "QT-Opt": https://arxiv.org/abs/1806.10293
"""

import importlib
import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import LinearSchedule, obs_as_tensor
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from torch.nn import functional as F

from sb3_course.common.checks import require as require_hyperparameter
from sb3_course.common.checks import require_positive_int
from sb3_course.common.spaces import check_spaces
from sb3_course.fqi.policies import CONTINUOUS_POLICIES, CEMQPolicy, CnnPolicy, FQIPolicy, MlpPolicy, MultiInputPolicy
from sb3_course.offline.datasets import load_dataset

SelfFQI = TypeVar("SelfFQI", bound="FQI")

LOSSES = ("huber", "mse")
COLLECTION_POLICIES = ("epsilon_greedy", "random")
SUPPORTED_ACTION_SPACES = (spaces.Discrete, spaces.Box)
# minibatches are gathered in blocks of about this many bytes of observations
BLOCK_BYTES = 64 * 2**20
SUPPORTED_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict)


@dataclass
class Transitions:
    """The whole dataset ``{(s_i, a_i, r_i, s'_i)}``, flattened over envs (numpy views of the replay buffer)."""

    observations: np.ndarray | dict[str, np.ndarray]
    actions: np.ndarray
    next_observations: np.ndarray | dict[str, np.ndarray]
    rewards: np.ndarray
    terminated: np.ndarray

    def __len__(self) -> int:
        return len(self.rewards)


def _rows(obs: np.ndarray | dict[str, np.ndarray], index: slice | np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(obs, dict):
        return {key: value[index] for key, value in obs.items()}
    return obs[index]


def _algorithm_classes(package_name: str) -> dict[str, type[BaseAlgorithm]]:
    package = importlib.import_module(package_name)
    names = getattr(package, "__all__", dir(package))
    classes = {name: getattr(package, name) for name in names}
    return {name.lower(): cls for name, cls in classes.items() if isinstance(cls, type) and issubclass(cls, BaseAlgorithm)}


def load_collection_model(spec: str | Path, device: th.device | str = "cpu") -> BaseAlgorithm:
    """
    Load a saved SB3-family model to collect data with.

    :param spec: ``"ALGO:PATH"`` (``ALGO`` a class name of stable_baselines3, sb3_contrib or sb3_course, any case,
        e.g. ``"ppo:logs/ppo.zip"``), or a ``PATH`` alone, whose algorithm is then found from the module of the saved
        policy class (``stable_baselines3.dqn.policies`` -> ``DQN``)
    :param device: device to load it on
    :return: the model, loaded with a replay buffer of size 1 (it only acts)
    """
    algo_name, _, path_name = str(spec).rpartition(":") if ":" in str(spec) else ("", "", str(spec))
    path = Path(path_name)
    if not path.is_file():
        raise ValueError(f"No saved model {str(path)!r}: collection_policy must be one of {COLLECTION_POLICIES}, a model, "
                         "or the path of a saved model ('ALGO:PATH' or 'PATH')")  # fmt: skip
    if algo_name:
        candidates = {**_algorithm_classes("stable_baselines3"), **_algorithm_classes("sb3_contrib")}
        candidates.update(_algorithm_classes("sb3_course"))
        if algo_name.lower() not in candidates:
            raise ValueError(f"Unknown algorithm {algo_name!r} in collection_policy; known: {', '.join(sorted(candidates))}")
        algo_class = candidates[algo_name.lower()]
    else:
        with zipfile.ZipFile(path) as archive:
            module_name = json.loads(archive.read("data"))["policy_class"]["__module__"]
        found = list(_algorithm_classes(module_name.rsplit(".", 1)[0]).values())
        if len(found) != 1:
            raise ValueError(f"Cannot tell which algorithm saved {str(path)!r} (its policy comes from {module_name}): "
                             f"use collection_policy='ALGO:{path}', e.g. 'ppo:{path}', or pass the loaded model")  # fmt: skip
        algo_class = found[0]
    kwargs: dict[str, Any] = {"buffer_size": 1} if issubclass(algo_class, OffPolicyAlgorithm) else {}
    return algo_class.load(path, device=device, **kwargs)


class FQI(OffPolicyAlgorithm):
    """
    Fitted Q-Iteration (Ernst et al., 2005; neural regressors as in Riedmiller, 2005), the "full fitted Q-iteration
    algorithm" of the lectures:

    1. collect ``train_freq`` (N) new transitions with the collection policy into the dataset ``{(s, a, r, s')}``;
    2. ``y_i <- r_i + gamma (1 - terminated_i) max_a' Q_phi(s'_i, a')``, computed **once** for the whole dataset with
       the previous iterate (in chunks under ``no_grad``), then frozen;
    3. ``phi <- argmin_phi sum_i (Q_phi(s_i, a_i) - y_i)^2`` (or the Huber loss) with ``gradient_steps`` (S) steps
       on minibatches of ``batch_size``;

    repeat 2-3 ``n_iterations`` (K) times, then go back to 1. Truncation is not termination: the terminal mask is
    ``dones * (1 - timeouts)`` (SB3 #284). With ``double_q`` the greedy action of the previous iterate is evaluated
    with the iterate before it. With ``reset_each_iteration`` the regressor is re-initialised before each fit, as in
    the original FQI (which fits from scratch).

    **Offline**: with ``dataset`` (a local Minari dataset id, a ``.pkl`` saved replay buffer or a ``ReplayBuffer``),
    ``learn()`` never steps the env: one timestep is one gradient step, so ``EvalCallback``, checkpoints and the zoo's
    ``-n`` work unchanged (the env is only reset, and used by evaluation callbacks).

    **Continuous actions** (``Box``): the regressor is a critic ``Q_phi(s, a)`` and every ``max_a`` (acting and
    targets) is searched by the cross-entropy method, as in QT-Opt; see the policy's ``cem_*`` parameters.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy; the continuous counterpart is
        picked for Box action spaces)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of the regression, it can be a function of the progress remaining
    :param buffer_size: Size of the dataset (replay buffer) in online mode
    :param learning_starts: Number of transitions collected uniformly at random before the first fit
    :param batch_size: Minibatch size of each gradient step
    :param gamma: Discount factor
    :param train_freq: N, the number of new transitions per collection round (collected as
        ``ceil(N / n_envs)`` steps of the vec env), or SB3's ``(frequency, "step" | "episode")``
    :param n_iterations: K, the number of fitted Q-iterations after each collection round
    :param gradient_steps: S, the number of gradient steps of each iteration's regression
    :param loss: ``"huber"`` or ``"mse"``
    :param max_grad_norm: The maximum value for the gradient clipping
    :param double_q: Double Q-learning targets (evaluate the greedy action with the iterate before)
    :param reset_each_iteration: Re-initialise the regressor (and its optimizer) before each iteration's fit
    :param target_batch_size: Number of transitions per chunk of the target pass (divided by the CEM population
        for continuous actions)
    :param collection_policy: ``"epsilon_greedy"`` (on the current Q), ``"random"``, a SB3 model or its ``.zip`` path
        (acting greedily, with the same epsilon)
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param action_noise: Box actions only: noise added to the greedy (CEM) action in the scaled action space, as in
        SB3's TD3 (e.g. ``OrnsteinUhlenbeckActionNoise``, or the zoo's ``noise_type`` / ``noise_std``); the
        epsilon-greedy replacement by a uniformly random action still applies on top
    :param dataset: offline dataset: a local Minari dataset id, a ``.pkl`` replay buffer path or a ``ReplayBuffer``
    :param replay_buffer_class: Replay buffer class to use (not ``HerReplayBuffer``: FQI fits the stored transitions)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: FQIPolicy | CEMQPolicy  # type: ignore[assignment]
    replay_buffer: ReplayBuffer
    exploration_schedule: Schedule

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 0,
        batch_size: int = 256,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1000,
        n_iterations: int = 10,
        gradient_steps: int = 100,
        loss: str = "huber",
        max_grad_norm: float = 10.0,
        double_q: bool = False,
        reset_each_iteration: bool = False,
        target_batch_size: int = 4096,
        collection_policy: str | BaseAlgorithm = "epsilon_greedy",
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        action_noise: ActionNoise | None = None,
        dataset: str | ReplayBuffer | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size=1 if dataset is not None else buffer_size,  # offline: the dataset replaces the buffer
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=1.0,  # not used: the frozen iterate is copied at each iteration
            gamma=gamma,
            train_freq=train_freq,  # type: ignore[arg-type]  # converted to steps in _setup_model
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,  # wrong s' at truncation (SB3 #934)
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,  # checked in _setup_model, with a clear error
            support_multi_env=True,
        )
        self.n_iterations = n_iterations
        self.loss = loss
        self.max_grad_norm = max_grad_norm
        self.double_q = double_q
        self.reset_each_iteration = reset_each_iteration
        self.target_batch_size = target_batch_size
        self.collection_policy = collection_policy
        self.exploration_fraction = exploration_fraction
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_rate = 0.0
        self.dataset = dataset
        # saved with the model: a dataset given as a ReplayBuffer object is not, and must be given again to train
        self.offline = dataset is not None
        self._n_iterations = 0
        self._losses: list[float] = []
        self._q_means: list[float] = []
        self._check_hyperparameters()
        if _init_setup_model:
            self._setup_model()
            if dataset is not None:
                self._load_dataset()

    def _check_hyperparameters(self) -> None:
        require = partial(require_hyperparameter, self)
        for name in ("n_iterations", "gradient_steps", "batch_size"):
            require_positive_int(self, name)
        require(self.loss in LOSSES, "loss", f"one of {LOSSES}")
        require(0.0 <= self.gamma <= 1.0, "gamma", "a float in [0, 1]")
        require(self.max_grad_norm > 0, "max_grad_norm", "a float > 0")
        require(self.target_batch_size >= 1, "target_batch_size", "an integer >= 1")
        for name in ("exploration_fraction", "exploration_initial_eps", "exploration_final_eps"):
            require(0.0 <= getattr(self, name) <= 1.0, name, "a float in [0, 1]")
        policy = self.collection_policy
        saved_path = str(policy).rpartition(":")[2] if isinstance(policy, (str, Path)) else ""
        require(
            policy in COLLECTION_POLICIES or isinstance(policy, BaseAlgorithm) or Path(saved_path).is_file(),
            "collection_policy",
            f"one of {COLLECTION_POLICIES}, a SB3 model, or the path of a saved one ('ALGO:PATH' or 'PATH')",
        )
        require(callable(self.learning_rate) or self.learning_rate > 0, "learning_rate", "a float > 0 or a schedule")

    def _setup_model(self) -> None:
        check_spaces(self, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)
        if self.action_noise is not None and not isinstance(self.action_space, spaces.Box):
            raise ValueError(f"Invalid action_noise={self.action_noise!r}: action noise needs a Box action space, "
                             f"not {self.action_space}")  # fmt: skip
        if isinstance(self.action_space, spaces.Box):
            self.policy_class = CONTINUOUS_POLICIES.get(self.policy_class, self.policy_class)
        if isinstance(self.train_freq, int):
            # N transitions per round: ceil(N / n_envs) steps of the vec env
            self.train_freq = TrainFreq(-(-self.train_freq // self.n_envs), TrainFrequencyUnit.STEP)  # type: ignore[assignment]
        super()._setup_model()
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        if self.replay_buffer_class is not None and issubclass(self.replay_buffer_class, HerReplayBuffer):
            raise ValueError(
                "Invalid replay_buffer_class=HerReplayBuffer: FQI fits the stored transitions, HER relabels samples"
            )
        # a saved collection model is loaded when collection starts (a model loaded only to act never needs it)
        self._collection_model: BaseAlgorithm | None = None

    def _load_dataset(self) -> None:
        assert self.dataset is not None
        self.replay_buffer = load_dataset(self.dataset, self.observation_space, self.action_space, self.device)

    # ---- the fitted Q-iteration -------------------------------------------------------------------------------------

    def transitions(self) -> Transitions:
        """The whole dataset as flat numpy views of the replay buffer (no copy)."""
        buffer = self.replay_buffer
        size = buffer.size()

        def flat(array: np.ndarray) -> np.ndarray:
            return array[:size].reshape(size * buffer.n_envs, *array.shape[2:])

        def flat_obs(obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | dict[str, np.ndarray]:
            return {key: flat(value) for key, value in obs.items()} if isinstance(obs, dict) else flat(obs)

        rewards = flat(buffer.rewards)
        if self._vec_normalize_env is not None:
            rewards = self._vec_normalize_env.normalize_reward(rewards)
        return Transitions(
            observations=flat_obs(buffer.observations),
            actions=flat(buffer.actions),
            next_observations=flat_obs(buffer.next_observations),
            rewards=rewards,
            # truncation is not termination: dones * (1 - timeouts) (SB3 #284)
            terminated=flat(buffer.dones) * (1.0 - flat(buffer.timeouts)),
        )

    def _to_tensor(self, obs: np.ndarray | dict[str, np.ndarray]) -> th.Tensor | dict[str, th.Tensor]:
        if self._vec_normalize_env is not None:
            obs = self._vec_normalize_env.normalize_obs(obs)  # type: ignore[assignment]
        return obs_as_tensor(obs, self.device)  # type: ignore[arg-type]

    def compute_targets(self, data: Transitions) -> th.Tensor:
        """
        ``y_i = r_i + gamma (1 - terminated_i) max_a' Q(s'_i, a')`` for the whole dataset with the current iterate,
        in chunks under ``no_grad``.

        :param data: the dataset
        :return: the targets, shape (len(data),), on the model's device
        """
        chunk = self.target_batch_size
        if isinstance(self.policy, CEMQPolicy):
            chunk = max(1, chunk // int(self.policy.cem_kwargs["population"]))
        targets = th.empty(len(data), device=self.device)
        self.policy.set_training_mode(False)
        with th.no_grad():
            for start in range(0, len(data), chunk):
                rows = slice(start, start + chunk)
                next_q_values = self.policy.max_q(self._to_tensor(_rows(data.next_observations, rows)), self.double_q)
                rewards = th.as_tensor(data.rewards[rows], device=self.device)
                not_terminal = 1.0 - th.as_tensor(data.terminated[rows], device=self.device)
                # 1-step target of the previous iterate, frozen for the whole iteration
                targets[rows] = rewards + self.gamma * not_terminal * next_q_values
        return targets

    def _fit_iteration(self, gradient_steps: int, callback: BaseCallback | None = None) -> bool:
        """
        One fitted Q-iteration: frozen targets for the whole dataset, then ``gradient_steps`` regression steps.

        :param gradient_steps: S
        :param callback: offline mode: called after every gradient step (one timestep)
        :return: False if the callback stopped training
        """
        data = self.transitions()
        targets = self.compute_targets(data)
        # the previous iterate becomes the frozen one (double Q-learning evaluates with it next time)
        self.policy.q_net_target.load_state_dict(self.policy.q_net.state_dict())
        if self.reset_each_iteration:
            self.policy.q_net.load_state_dict(self.policy.make_q_net().state_dict())
            self.policy.optimizer.state.clear()
        self.policy.set_training_mode(True)
        for obs, actions, target_q_values in self._minibatches(data, targets, gradient_steps):
            self._regression_step(obs, actions, target_q_values)
            if callback is not None:
                self.num_timesteps += 1
                callback.update_locals(locals())
                if not callback.on_step():
                    return False
        self._n_iterations += 1
        self.logger.record("train/target_mean", targets.mean().item())
        return True

    def _minibatches(
        self, data: Transitions, targets: th.Tensor, gradient_steps: int
    ) -> Iterator[tuple[th.Tensor | dict[str, th.Tensor], th.Tensor, th.Tensor]]:
        """
        ``gradient_steps`` minibatches of ``batch_size`` transitions drawn uniformly with replacement, gathered and
        moved to the device in blocks of many steps (about 64 MiB of observations each), not one step at a time.
        """
        row_bytes = sum(value[0].nbytes for value in data.observations.values()) if isinstance(data.observations, dict) \
            else data.observations[0].nbytes  # fmt: skip
        steps_per_block = max(1, BLOCK_BYTES // max(1, row_bytes * self.batch_size))
        for first in range(0, gradient_steps, steps_per_block):
            n_steps = min(steps_per_block, gradient_steps - first)
            indices = np.random.randint(0, len(data), size=n_steps * self.batch_size)
            obs = self._to_tensor(_rows(data.observations, indices))
            actions = th.as_tensor(data.actions[indices], device=self.device)
            block_targets = targets[th.as_tensor(indices, device=self.device)]
            for step in range(n_steps):
                rows = slice(step * self.batch_size, (step + 1) * self.batch_size)
                step_obs = {key: value[rows] for key, value in obs.items()} if isinstance(obs, dict) else obs[rows]
                yield step_obs, actions[rows], block_targets[rows]

    def _regression_step(self, obs: th.Tensor | dict[str, th.Tensor], actions: th.Tensor, target_q_values: th.Tensor) -> None:
        """One gradient step on ``loss(Q_phi(s_i, a_i), y_i)`` over a minibatch."""
        current_q_values = self.policy.q_value(obs, actions)
        loss_fn = F.smooth_l1_loss if self.loss == "huber" else F.mse_loss
        loss = loss_fn(current_q_values, target_q_values)
        self.policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.q_net.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        self._n_updates += 1
        self._losses.append(loss.item())
        self._q_means.append(current_q_values.mean().item())

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """Online mode: ``n_iterations`` fitted Q-iterations of ``gradient_steps`` steps after each collection round."""
        self._update_learning_rate(self.policy.optimizer)
        self._losses, self._q_means = [], []
        for _ in range(self.n_iterations):
            self._fit_iteration(gradient_steps)
        self._record_train_logs()

    def _record_train_logs(self) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/n_iterations", self._n_iterations)
        if self._losses:
            self.logger.record("train/loss", float(np.mean(self._losses)))
            self.logger.record("train/q_mean", float(np.mean(self._q_means)))

    def learn(
        self: SelfFQI,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "FQI",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfFQI:
        if not self.offline:
            return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        if self.dataset is None:
            raise ValueError("This offline model was trained on a ReplayBuffer object, which is not saved: "
                             "load it with FQI.load(path, dataset=buffer) to train it again")  # fmt: skip
        return self._learn_offline(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _learn_offline(
        self: SelfFQI,
        total_timesteps: int,
        callback: MaybeCallback,
        log_interval: int,
        tb_log_name: str,
        reset_num_timesteps: bool,
        progress_bar: bool,
    ) -> SelfFQI:
        """Fully offline: fitted Q-iterations on the dataset until ``total_timesteps`` gradient steps; the env never steps."""
        if self.replay_buffer.size() <= 1:
            self._load_dataset()  # a loaded model gets its dataset back only when it trains again
        # BaseAlgorithm's set-up: OffPolicyAlgorithm's would mark the dataset's last transition as done
        total_timesteps, callback = BaseAlgorithm._setup_learn(
            self, total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        self.policy.set_training_mode(True)
        iteration = 0
        while self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self._update_learning_rate(self.policy.optimizer)
            self._losses, self._q_means = [], []
            steps = min(self.gradient_steps, total_timesteps - self.num_timesteps)
            continue_training = self._fit_iteration(steps, callback)
            self._record_train_logs()
            iteration += 1
            if log_interval is not None and iteration % log_interval == 0:
                self.logger.record("time/iterations", iteration, exclude="tensorboard")
                self.logger.dump(step=self.num_timesteps)
            if not continue_training:
                break
        callback.on_training_end()
        return self

    # ---- acting -----------------------------------------------------------------------------------------------------

    def _on_step(self) -> None:
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _epsilon_greedy(self, actor: BaseAlgorithm, observation: Any, action_noise: ActionNoise | None = None) -> np.ndarray:
        """
        Greedy actions of ``actor`` (plus ``action_noise``, Box actions), each replaced by a uniformly random one with
        probability ``exploration_rate``.
        """
        explore = np.random.rand(self.n_envs) < self.exploration_rate
        noise = action_noise() if action_noise is not None else None  # drawn every step: OU noise is a process
        if explore.all():  # no greedy action is needed
            return np.array([self.action_space.sample() for _ in range(self.n_envs)])
        actions, _ = actor.predict(observation, deterministic=True)
        if noise is not None:
            # as SB3's TD3: in the scaled space, clipped to its bounds
            actions = self.policy.unscale_action(np.clip(self.policy.scale_action(actions) + noise, -1.0, 1.0))
        for env_idx in np.flatnonzero(explore):
            actions[env_idx] = self.action_space.sample()
        return actions

    def _collector(self) -> BaseAlgorithm:
        """The model whose greedy actions are collected: ourselves, or the given collection model."""
        if isinstance(self.collection_policy, BaseAlgorithm):
            return self.collection_policy
        if self.collection_policy in COLLECTION_POLICIES:
            return self
        if self._collection_model is None:
            self._collection_model = load_collection_model(self.collection_policy, self.device)  # type: ignore[arg-type]
        return self._collection_model

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.collection_policy == "random" or self.num_timesteps < learning_starts:
            action = np.array([self.action_space.sample() for _ in range(n_envs)])
        else:
            action = self._epsilon_greedy(self._collector(), self._last_obs, action_noise)
        if isinstance(self.action_space, spaces.Box):
            # SB3's off-policy buffers store Box actions scaled to [-1, 1]
            return action, self.policy.scale_action(action)
        return action, action

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Greedy action of the current iterate; with ``deterministic=False``, epsilon-greedy (as SB3's DQN).
        """
        if not deterministic and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                first = observation[next(iter(observation))] if isinstance(observation, dict) else observation
                return np.array([self.action_space.sample() for _ in range(len(first))]), state
            return np.array(self.action_space.sample()), state
        return self.policy.predict(observation, state, episode_start, deterministic)

    def q_values(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """
        :param observations: a batch of observations
        :return: ``Q(s, a)`` for every action, shape (batch, n_actions) (discrete actions only)
        """
        if not isinstance(self.policy, FQIPolicy):
            raise ValueError("q_values needs a Discrete action space; for Box actions use policy.q_value(obs, actions)")
        obs_tensor, _ = self.policy.obs_to_tensor(observations)
        with th.no_grad():
            return self.policy.q_values(obs_tensor).cpu().numpy()

    def _excluded_save_params(self) -> list[str]:
        # the dataset stays where it is (a ReplayBuffer object is excluded); the collection model is not saved
        excluded = [*super()._excluded_save_params(), "_collection_model", "exploration_schedule", "_losses", "_q_means"]
        if not isinstance(self.dataset, (str, Path)):
            excluded.append("dataset")
        if isinstance(self.collection_policy, BaseAlgorithm):
            excluded.append("collection_policy")
        return excluded

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
