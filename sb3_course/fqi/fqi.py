"""Fitted Q-Iteration, online and fully offline, with CEM for continuous actions (see docs/algorithms/fqi.md)."""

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
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import LinearSchedule, obs_as_tensor, polyak_update
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from torch.nn import functional as F

from sb3_course.common import finite
from sb3_course.common.checks import (
    check_base_arguments,
    require,
    require_bool,
    require_choice,
    require_float,
    require_int,
    require_lr,
    require_train_freq,
)
from sb3_course.common.given_files import OpensOnlyGivenFiles
from sb3_course.common.interrupt import closes_callbacks_on_error
from sb3_course.common.obs import Observation, first_array
from sb3_course.common.random_state import SavesRandomState
from sb3_course.common.spaces import check_spaces
from sb3_course.common.targets import TensorObs, frozen_targets
from sb3_course.common.transitions import Transitions, check_last_added, check_loss, check_targets, sample_minibatches
from sb3_course.fqi.collection import COLLECTION_POLICIES, is_collection_policy, load_collector, noisy_epsilon_greedy
from sb3_course.fqi.policies import (
    CONTINUOUS_POLICIES,
    CEMQPolicy,
    CnnPolicy,
    FQIPolicy,
    MlpPolicy,
    MultiInputPolicy,
    upgrade_parameters,
)
from sb3_course.offline.datasets import check_dataset, load_dataset

SelfFQI = TypeVar("SelfFQI", bound="FQI")

LOSSES = ("huber", "mse")
SUPPORTED_ACTION_SPACES = (spaces.Discrete, spaces.Box)
SUPPORTED_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict)


class FQI(SavesRandomState, OpensOnlyGivenFiles, OffPolicyAlgorithm):
    """
    Fitted Q-Iteration (FQI), the "full fitted Q-iteration algorithm" of the lectures with neural regressors: after
    each round of ``train_freq`` (N) new transitions, ``n_iterations`` (K) times, the targets
    ``y_i = r_i + gamma (1 - terminated_i) max_a' Q(s'_i, a')`` of the previous iterate are computed once for the whole
    dataset and frozen, and ``Q_phi`` is regressed on them with ``gradient_steps`` (S) minibatch steps. With a
    ``dataset`` it learns fully offline; with ``Box`` actions every ``max_a`` is searched by the cross-entropy method.

    Paper: https://jmlr.org/papers/v6/ernst05a.html, https://arxiv.org/abs/1806.10293 (QT-Opt, CEM); see docs/algorithms/fqi.md

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy; their CEM twin for Box actions)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of the regression, it can be a function of the progress remaining
    :param buffer_size: Size of the dataset (replay buffer) in online mode
    :param learning_starts: Number of transitions collected uniformly at random before the first fit
    :param batch_size: Minibatch size of each gradient step
    :param gamma: Discount factor
    :param train_freq: N, the number of new transitions per collection round (collected as
        ``ceil(N / n_envs)`` steps of the vec env), or SB3's ``(frequency, "step" | "episode")``
    :param n_iterations: K, the number of fitted Q-iterations after each collection round (offline: not used, the
        iterations follow one another until ``total_timesteps`` gradient steps)
    :param gradient_steps: S, the number of gradient steps of each iteration's regression
    :param loss: ``"huber"`` or ``"mse"``
    :param max_grad_norm: The maximum value for the gradient clipping
    :param double_q: Double Q-learning targets (evaluate the greedy action with the iterate before)
    :param reset_each_iteration: Re-initialise the regressor (and its optimizer) before each iteration's fit
    :param iterate_averaging: beta, the weight of the previous iterate in the new one: after each fit,
        ``Q_{k+1} = beta Q_k + (1 - beta) Q_phi`` (in parameter space, as SB3's Polyak update), a damped step that
        averages out the fit's noise; 0: plain FQI
    :param target_batch_size: Number of transitions per chunk of the target pass (divided by ``n_critics``, and by
        the CEM population for continuous actions: the activations of a chunk stay the size of one network's)
    :param collection_policy: ``"epsilon_greedy"`` (on the current Q), ``"random"``, a SB3 model or its ``.zip`` path
        (acting greedily, with the same epsilon)
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param action_noise: Box actions only: noise added to the greedy (CEM) action in the scaled action space, as in
        SB3's TD3 (e.g. ``OrnsteinUhlenbeckActionNoise``); the epsilon-greedy random actions still apply on top
    :param dataset: offline dataset: a local Minari dataset id, a ``.pkl`` replay buffer path or a ``ReplayBuffer``;
        ``learn()`` then never steps the env, and one timestep is one gradient step
    :param allow_pickle: read a ``.pkl`` dataset, and load a saved ``collection_policy`` with ``ALGO.load`` (by
        default with ``safe_load``), which un-pickles (runs) them: only for files you trust (not saved: give it again
        to ``FQI.load``, with the ``dataset``, as a loaded model opens no file its zip names)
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
    # what a saved FQI names on disk, opened after load() only if given again (see OpensOnlyGivenFiles)
    file_fields = ("dataset", "collection_policy")
    trust_fields = ("allow_pickle",)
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
        iterate_averaging: float = 0.0,
        target_batch_size: int = 4096,
        collection_policy: str | BaseAlgorithm = "epsilon_greedy",
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        action_noise: ActionNoise | None = None,
        dataset: str | ReplayBuffer | None = None,
        allow_pickle: bool = False,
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
        check_base_arguments(verbose, stats_window_size, policy_kwargs, seed, tensorboard_log)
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
        self.iterate_averaging = iterate_averaging
        self.target_batch_size = target_batch_size
        self.collection_policy = collection_policy
        self.exploration_fraction = exploration_fraction
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_rate = 0.0
        self.dataset = dataset
        # saved with the model: a dataset given as a ReplayBuffer object is not, and must be given again to train
        self.offline = dataset is not None
        self.allow_pickle = allow_pickle
        self._n_iterations = 0
        # offline: the callback of the learn() under way, called after each gradient step (see _on_gradient_step)
        self._offline_callback: BaseCallback | None = None
        self._check_hyperparameters()
        if _init_setup_model:
            self._setup_model()
            if dataset is not None:
                self.replay_buffer = self._load_dataset()

    def _check_hyperparameters(self) -> None:
        for name in ("n_iterations", "gradient_steps", "batch_size", "buffer_size", "target_batch_size"):
            require_int(self, name, 1)
        require_int(self, "learning_starts", 0)
        require_choice(self, "loss", LOSSES)
        for name in ("gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps"):
            require_float(self, name, 0.0, 1.0)
        require_float(self, "iterate_averaging", 0.0, 1.0, high_open=True)
        if self.reset_each_iteration and self.iterate_averaging > 0:
            raise ValueError(
                f"Invalid iterate_averaging={self.iterate_averaging!r}: expected 0 with "
                "reset_each_iteration=True (a fresh regressor is no average of the iterate)"
            )
        require_float(self, "max_grad_norm", 0.0, low_open=True, allow_inf=True)
        for name in ("double_q", "reset_each_iteration", "allow_pickle"):
            require_bool(self, name)
        require_lr(self, "learning_rate")
        require_train_freq(self, "train_freq")
        accepted = f"one of {COLLECTION_POLICIES}, a SB3 model, or the path of a saved one ('ALGO:PATH' or 'PATH')"
        require(self, is_collection_policy(self.collection_policy), "collection_policy", accepted)
        noise = self.action_noise
        require(self, noise is None or isinstance(noise, ActionNoise), "action_noise", "None or a SB3 ActionNoise")
        check_dataset(self.dataset, allow_none=True)
        buffer_class = self.replay_buffer_class
        valid_class = buffer_class is None or (isinstance(buffer_class, type) and issubclass(buffer_class, ReplayBuffer))
        require(self, valid_class, "replay_buffer_class", "None or a subclass of SB3's ReplayBuffer")

    def _setup_model(self) -> None:
        check_spaces(self, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)
        if self.action_noise is not None and not isinstance(self.action_space, spaces.Box):
            raise ValueError(
                f"Invalid action_noise={self.action_noise!r}: action noise needs a Box action space, not {self.action_space}"
            )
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

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        # a zip of 0.2.x holds several critics as separate networks: converted to the batched layout
        params = load_path_or_dict
        if not isinstance(params, dict):
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
        super().set_parameters(upgrade_parameters(params, self.policy), exact_match, device)  # type: ignore[arg-type]

    def _load_dataset(self) -> ReplayBuffer:
        """:return: the offline dataset, read (unless only the zip this model was loaded from names it), checked finite"""
        self.require_given("dataset")
        assert self.dataset is not None, "an offline model has a dataset"
        buffer = load_dataset(self.dataset, self.observation_space, self.action_space, self.device, self.allow_pickle)
        Transitions.from_replay_buffer(buffer).check_finite()  # a NaN / inf in the dataset stops training before any fit
        return buffer

    def _names_file(self, name: str, value: Any) -> bool:
        return super()._names_file(name, value) and value not in COLLECTION_POLICIES

    def transitions(self) -> Transitions:
        """The whole dataset as flat numpy views of the replay buffer (no copy)."""
        return Transitions.from_replay_buffer(self.replay_buffer, self._vec_normalize_env)

    def _to_tensor(self, obs: Observation) -> TensorObs:
        if self._vec_normalize_env is not None:
            obs = self._vec_normalize_env.normalize_obs(obs)  # type: ignore[assignment]
        return obs_as_tensor(obs, self.device)  # type: ignore[arg-type]

    def compute_targets(self, data: Transitions) -> th.Tensor:
        """
        :param data: the dataset
        :return: ``y_i = r_i + gamma (1 - terminated_i) max_a' Q(s'_i, a')`` of the current iterate for the whole
            dataset (in chunks of ``target_batch_size`` divided by ``n_critics`` and, for Box actions, by the CEM
            population), shape (len(data),), on the model's device
        """
        chunk = self.target_batch_size // self.policy.n_critics
        if isinstance(self.policy, CEMQPolicy):
            chunk //= int(self.policy.cem_kwargs["population"])
        chunk = max(1, chunk)
        self.policy.set_training_mode(False)

        def max_q(next_obs: TensorObs, rows: slice) -> th.Tensor:
            return self.policy.max_q(next_obs, self.double_q)

        return frozen_targets(data, max_q, self.gamma, chunk, self._to_tensor, self.device)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """
        K = ``n_iterations`` fitted Q-iterations on the whole dataset (offline: one, which ``learn()`` repeats), each a
        regression of S = ``gradient_steps`` minibatch steps on frozen targets.
        """
        self._update_learning_rate(self.policy.optimizer)
        loss_fn = F.smooth_l1_loss if self.loss == "huber" else F.mse_loss
        data = self.transitions()
        losses, q_means = [], []
        parameters = list(self.policy.q_net.parameters())  # once, not a module walk per step
        for _ in range(1 if self.offline else self.n_iterations):
            # (1) y_i = r_i + gamma (1 - terminated_i) max_a' Q_k(s'_i, a'): once for the whole dataset, then frozen
            targets = self.compute_targets(data)
            target_mean = check_targets(targets, when := f"iteration {self._n_iterations}, num_timesteps={self.num_timesteps}")
            # (2) the previous iterate becomes the frozen one (double Q-learning evaluates with it next time)
            self.policy.q_net_target.load_state_dict(self.policy.q_net.state_dict())
            if self.reset_each_iteration:
                # as the original FQI: the new iterate is fitted from scratch
                self.policy.q_net.load_state_dict(self.policy.make_q_net().state_dict())
                self.policy.optimizer.state.clear()
            # (3) S gradient steps towards phi = argmin_phi sum_i loss(Q_phi(s_i, a_i), y_i)
            self.policy.set_training_mode(True)
            minibatches = sample_minibatches(data, targets, batch_size, gradient_steps, self._to_tensor)
            for obs, actions, target_q_values in minibatches:
                current_q_values = self.policy.critic_values(obs, actions)  # (batch, n_critics): each regressed on y
                # the sum of the critics' losses, as one reduction: n_critics x the mean over (batch, n_critics)
                loss = loss_fn(current_q_values, target_q_values.unsqueeze(1).expand_as(current_q_values))
                loss = loss * current_q_values.shape[1]
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(parameters, self.max_grad_norm)
                self.policy.optimizer.step()
                self._n_updates += 1
                # kept on the device: read once per iteration, not once per step
                losses.append(loss.detach())
                q_means.append(current_q_values.detach().mean())
                continue_training = self._on_gradient_step(locals())  # offline: a timestep, the callback's step
                if not continue_training:
                    break
            check_loss(float(losses[-1]), when)  # (a NaN loss makes every later one NaN)
            if not continue_training:
                break  # stopped within the iteration: it does not count
            if self.iterate_averaging > 0:
                # (4) Q_{k+1} = beta Q_k + (1 - beta) Q_phi: a damped step, which averages out the fit's noise
                polyak_update(self.policy.q_net_target.parameters(), self.policy.q_net.parameters(), self.iterate_averaging)
            self._n_iterations += 1
            self.logger.record("train/target_mean", target_mean)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/n_iterations", self._n_iterations)
        self.logger.record("train/loss", th.stack(losses).mean().item())
        self.logger.record("train/q_mean", th.stack(q_means).mean().item())

    @closes_callbacks_on_error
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
        self._learn_offline(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        return self

    def _learn_offline(
        self,
        total_timesteps: int,
        callback: MaybeCallback,
        log_interval: int,
        tb_log_name: str,
        reset_num_timesteps: bool,
        progress_bar: bool,
    ) -> None:
        """
        ``learn()`` with a dataset: the env never steps, one timestep is one gradient step (the callback follows each),
        and iterations of ``gradient_steps`` steps follow one another until ``total_timesteps`` gradient steps.
        """
        if self.dataset is None:
            raise ValueError(
                "This offline model was trained on a ReplayBuffer object, which is not saved: "
                "load it with FQI.load(path, dataset=buffer) to train it again"
            )
        # a loaded model gets its dataset back only when it trains again
        if self.replay_buffer.size() <= 1:
            self.replay_buffer = self._load_dataset()
        self._restore_random_state(reset_num_timesteps)
        total_timesteps, callback = BaseAlgorithm._setup_learn(  # OffPolicyAlgorithm's marks the last transition done
            self, total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        self._offline_callback = callback
        try:
            iteration = 0
            while self.num_timesteps < total_timesteps:
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                # one fitted Q-iteration of S steps (fewer at the end of the budget)
                n_iterations = self._n_iterations
                self.train(min(self.gradient_steps, total_timesteps - self.num_timesteps), self.batch_size)
                iteration += 1
                if log_interval is not None and iteration % log_interval == 0:
                    self.logger.record("time/iterations", iteration, exclude="tensorboard")
                    self.logger.dump(step=self.num_timesteps)
                if self._n_iterations == n_iterations:
                    break  # the callback stopped training within the iteration
        finally:
            self._offline_callback = None
        callback.on_training_end()

    def _on_gradient_step(self, train_locals: dict[str, Any]) -> bool:
        """
        After each gradient step of ``train()``. Offline, a gradient step is one timestep, and the callback's step;
        online, SB3's ``collect_rollouts`` calls the callback after each env step, and this does nothing.

        :param train_locals: the locals of ``train()``, for the callback
        :return: False if the callback stops training
        """
        if self._offline_callback is None:
            return True
        self.num_timesteps += 1
        self._offline_callback.update_locals(train_locals)
        return self._offline_callback.on_step()

    def _on_step(self) -> None:
        check_last_added(self.replay_buffer, self.num_timesteps)  # the step just stored: NaN / inf stop training here
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """:return: the actions of the collection policy to step the envs with, and to store (``Box``: scaled to [-1, 1])"""
        assert self._last_obs is not None, "self._last_obs was not set"
        if self.num_timesteps == self._num_timesteps_at_start:  # the first step of learn(): the env was just reset
            finite.check_observation(self._last_obs, "reset observation", f"num_timesteps={self.num_timesteps}")
        if self.collection_policy == "random" or self.num_timesteps < learning_starts:
            action = np.array([self.action_space.sample() for _ in range(n_envs)])
        else:
            action = noisy_epsilon_greedy(self._collector(), self._last_obs, self.exploration_rate, self.policy, action_noise)
        if isinstance(self.action_space, spaces.Box):
            # SB3's off-policy buffers store Box actions scaled to [-1, 1]
            return action, self.policy.scale_action(action)
        return action, action

    def _collector(self) -> BaseAlgorithm:
        """:return: the model whose greedy actions are collected: this one, or the collection model (loaded once)"""
        if isinstance(self.collection_policy, BaseAlgorithm):
            return self.collection_policy
        if self.collection_policy in COLLECTION_POLICIES:
            return self
        if self._collection_model is None:
            self.require_given("collection_policy")
            self._collection_model = load_collector(self.collection_policy, self.device, self.allow_pickle)
        return self._collection_model

    def predict(
        self,
        observation: Observation,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Greedy action of the current iterate; with ``deterministic=False``, epsilon-greedy as SB3's DQN."""
        if not deterministic and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                return np.array([self.action_space.sample() for _ in range(len(first_array(observation)))]), state
            return np.array(self.action_space.sample()), state
        return self.policy.predict(observation, state, episode_start, deterministic)

    def q_values(self, observations: Observation) -> np.ndarray:
        """
        :param observations: a batch of observations
        :return: ``Q(s, a)`` for every action, shape (batch, n_actions) (discrete actions only)
        """
        if not isinstance(self.policy, FQIPolicy):
            raise ValueError("q_values needs a Discrete action space; for Box actions use policy.q_value(obs, actions)")
        return self.policy.q_values_of(observations)

    def action_value(self, observations: Observation, actions: np.ndarray) -> np.ndarray:
        """
        The value estimate the callbacks ask for: ``Q(s_i, a_i)`` of the current iterate.

        :param observations: a batch of observations, as the env returns them
        :param actions: the actions taken in them, as the env receives them (``Box``: in the env's bounds)
        :return: ``Q(s_i, a_i)``, shape (batch,)
        """
        return self.policy.action_value(observations, actions)

    def _excluded_save_params(self) -> list[str]:
        # the dataset stays where it is (a ReplayBuffer object is excluded); the collection model is not saved
        excluded = [*super()._excluded_save_params(), "_collection_model", "exploration_schedule", "_offline_callback"]
        if not isinstance(self.dataset, (str, Path)):
            excluded.append("dataset")
        if isinstance(self.collection_policy, BaseAlgorithm):
            excluded.append("collection_policy")
        return excluded

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
