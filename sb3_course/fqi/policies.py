"""
Q-function regressors of Fitted Q-Iteration. The policy holds the current iterate ``q_net`` and the frozen previous
iterate ``q_net_target``.

* Discrete actions: SB3's DQN policies (a Q-network with one output per action), plus the two operations FQI needs.
* Box actions: a critic ``Q(s, a)`` (SB3's ``ContinuousCritic``), maximised over actions by the cross-entropy method.
"""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_course.common.cem import cem_maximize, seeded_generator
from sb3_course.common.checks import require_float, require_int
from sb3_course.common.ensemble import EnsembleCritic, EnsembleQNetwork, critic_values
from sb3_course.common.obs import Observation
from sb3_course.common.optim import fused_by_default
from sb3_course.common.torch_layers import DQN2013CNN, cnn_extractor_kwargs
from sb3_course.common.value_estimates import q_of_actions


class FQIPolicy(DQNPolicy):
    """
    FQI policy for ``Discrete`` actions: SB3's ``DQNPolicy`` with FQI's two operations. As with ``NatureCNN``, the
    Q-network has no hidden layers after a ``DQN2013CNN`` by default (``net_arch=[]``).

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (``lr_schedule(1)`` is the initial value)
    :param net_arch: Hidden layers of the Q-network (default ``[64, 64]``; ``[]`` after a CNN)
    :param activation_fn: Activation function
    :param n_critics: Number of Q-networks fitted to the same targets, the Q-value being their minimum
        (:class:`~sb3_course.common.ensemble.EnsembleQNetwork`, in one batched pass); 1: SB3's ``QNetwork``
    :param features_extractor_class: Features extractor
    :param features_extractor_kwargs: Keyword arguments of the features extractor
    :param normalize_images: Divide image observations by 255
    :param optimizer_class: Optimizer
    :param optimizer_kwargs: Keyword arguments of the optimizer (``fused=True`` unless ``fused`` or ``foreach`` is
        given, where the optimizer has a fused form)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        n_critics: int = 1,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        require_int(dict(n_critics=n_critics), "n_critics", 1)
        self.n_critics = n_critics  # read by make_q_net, which DQNPolicy's constructor calls
        if net_arch is None and issubclass(features_extractor_class, DQN2013CNN):
            net_arch = []  # DQNPolicy does this for NatureCNN only
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=cnn_extractor_kwargs(
                features_extractor_class, features_extractor_kwargs, normalize_images
            ),
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=fused_by_default(optimizer_class, optimizer_kwargs),
        )

    def make_q_net(self) -> QNetwork | EnsembleQNetwork:  # type: ignore[override]
        if self.n_critics == 1:
            return super().make_q_net()
        net_args = [self._update_features_extractor(self.net_args, features_extractor=None) for _ in range(self.n_critics)]
        return EnsembleQNetwork(net_args).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "n_critics": self.n_critics}

    def q_value(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: Observations
        :param actions: Actions taken in them, shape (batch, 1)
        :return: ``Q_phi(s, a)`` of the current iterate, shape (batch,)
        """
        return self.q_net(obs).gather(1, actions.long().reshape(-1, 1)).flatten()

    def critic_values(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """:return: every Q-network's ``Q_phi(s, a)``, the regression's outputs, shape (batch, n_critics)"""
        return critic_values(self.q_net, obs, actions)

    def max_q(self, obs: PyTorchObs, double_q: bool) -> th.Tensor:
        """
        :param obs: Next observations ``s'``
        :param double_q: Evaluate the current iterate's greedy action with the frozen previous iterate
        :return: ``max_a' Q(s', a')``, shape (batch,)
        """
        q_values = self.q_net(obs)
        if not double_q:
            return q_values.max(dim=1).values
        greedy = q_values.argmax(dim=1, keepdim=True)
        return self.q_net_target(obs).gather(1, greedy).flatten()

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :return: ``Q_phi(s, .)`` for every action, shape (batch, n_actions)
        """
        return self.q_net(obs)

    def q_values_of(self, observations: Observation) -> np.ndarray:
        """
        :param observations: a batch of observations, as the env returns them
        :return: ``Q_phi(s, .)`` for every action, shape (batch, n_actions)
        """
        obs_tensor, _ = self.obs_to_tensor(observations)
        with th.no_grad():
            return self.q_values(obs_tensor).cpu().numpy()

    def action_value(self, observations: Observation, actions: np.ndarray) -> np.ndarray:
        """
        :param observations: a batch of observations, as the env returns them
        :param actions: the actions taken in them, as the env receives them
        :return: ``Q_phi(s_i, a_i)``, shape (batch,)
        """
        return q_of_actions(self.q_values_of(observations), actions)


class CnnPolicy(FQIPolicy):
    """
    FQI policy for image observations; see :class:`FQIPolicy` for the parameters. The default features extractor is
    ``DQN2013CNN``, the Q-network of the lectures (Mnih et al. 2013), followed by the linear layer of Q-values;
    pass ``features_extractor_class=NatureCNN`` for the larger network of the Nature DQN (2015).
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Discrete, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", DQN2013CNN)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class MultiInputPolicy(FQIPolicy):
    """FQI policy for ``Dict`` observations (``CombinedExtractor``); see ``DQNPolicy`` for the parameters."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Discrete, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class CEMQPolicy(BasePolicy):
    """
    FQI policy for ``Box`` actions: a critic ``Q_phi(s, a)`` on actions scaled to ``[-1, 1]``, whose argmax over
    actions (for acting and for the targets) is searched by the cross-entropy method, batched over states.

    :param observation_space: Observation space
    :param action_space: Action space (``Box``)
    :param lr_schedule: Learning rate schedule (``lr_schedule(1)`` is the initial value)
    :param net_arch: Hidden layers of the critic
    :param activation_fn: Activation function
    :param n_critics: Number of critics fitted to the same targets, the Q-value being their minimum (as TD3's)
    :param cem_iterations: CEM iterations per argmax
    :param cem_population: Actions sampled per state and CEM iteration
    :param cem_elite_frac: Fraction of the population kept as elites
    :param cem_initial_std: Standard deviation of the first CEM distribution (in the scaled action space; 1.0 reaches
        the bounds, where bang-bang optima of torque-limited tasks lie)
    :param features_extractor_class: Features extractor
    :param features_extractor_kwargs: Keyword arguments of the features extractor
    :param normalize_images: Divide image observations by 255
    :param optimizer_class: Optimizer
    :param optimizer_kwargs: Keyword arguments of the optimizer (``fused=True`` unless ``fused`` or ``foreach`` is
        given, where the optimizer has a fused form)
    """

    q_net: ContinuousCritic | EnsembleCritic
    q_net_target: ContinuousCritic | EnsembleCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        n_critics: int = 1,
        cem_iterations: int = 3,
        cem_population: int = 64,
        cem_elite_frac: float = 0.1,
        cem_initial_std: float = 1.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            cnn_extractor_kwargs(features_extractor_class, features_extractor_kwargs, normalize_images),
            optimizer_class=optimizer_class,
            optimizer_kwargs=fused_by_default(optimizer_class, optimizer_kwargs),
            normalize_images=normalize_images,
            squash_output=True,  # actions live in [-1, 1]; predict() unscales them to the env's bounds
        )
        cem = dict(cem_iterations=cem_iterations, cem_population=cem_population, n_critics=n_critics)
        require_int(cem, "n_critics", 1)
        self.n_critics = n_critics
        require_int(cem, "cem_iterations", 1)
        require_int(cem, "cem_population", 2)
        require_float(dict(cem_elite_frac=cem_elite_frac), "cem_elite_frac", 0.0, 1.0, low_open=True)
        require_float(dict(cem_initial_std=cem_initial_std), "cem_initial_std", 0.0, low_open=True)
        self.net_arch = [256, 256] if net_arch is None else net_arch
        self.activation_fn = activation_fn
        self.cem_kwargs = dict(
            iterations=cem_iterations, population=cem_population, elite_frac=cem_elite_frac, initial_std=cem_initial_std
        )
        self.action_dim = get_action_dim(action_space)
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        self.optimizer = self.optimizer_class(self.q_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def make_q_net(self) -> ContinuousCritic | EnsembleCritic:
        features_extractor = self.make_features_extractor()
        critic = ContinuousCritic(
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            net_arch=self.net_arch,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            n_critics=self.n_critics,
            share_features_extractor=False,  # the critic's loss trains its features extractor
        )
        # one network: SB3's critic as it is; several: the same networks in one batched pass
        return (critic if self.n_critics == 1 else EnsembleCritic(critic)).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                n_critics=self.n_critics,
                cem_iterations=self.cem_kwargs["iterations"],
                cem_population=self.cem_kwargs["population"],
                cem_elite_frac=self.cem_kwargs["elite_frac"],
                cem_initial_std=self.cem_kwargs["initial_std"],
                lr_schedule=self._dummy_schedule,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    def q_value(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: Observations
        :param actions: Scaled actions in ``[-1, 1]``, shape (batch, action_dim)
        :return: ``Q_phi(s, a)`` of the current iterate, shape (batch,)
        """
        return self.critic_values(obs, actions).min(dim=1).values

    def critic_values(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """:return: every critic's ``Q_phi(s, a)``, the regression's outputs, shape (batch, n_critics)"""
        return critic_values(self.q_net, obs, actions)

    def action_value(self, observations: Observation, actions: np.ndarray) -> np.ndarray:
        """
        :param observations: a batch of observations, as the env returns them
        :param actions: the actions taken in them, in the env's bounds
        :return: ``Q_phi(s_i, a_i)``, shape (batch,)
        """
        # the critic takes the actions scaled to [-1, 1]
        scaled = th.as_tensor(self.scale_action(np.asarray(actions)), device=self.device)
        obs_tensor, _ = self.obs_to_tensor(observations)
        with th.no_grad():
            return self.q_value(obs_tensor, scaled).cpu().numpy()

    def cem_argmax(
        self, obs: PyTorchObs, q_net: ContinuousCritic | EnsembleCritic, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :param obs: A batch of observations
        :param q_net: The critic to maximise
        :param deterministic: Search with a generator of its own, seeded afresh at each call (the same observations
            give the same actions; the global generator is not drawn); False: with the global generator (the
            targets, and the collection, whose seeded runs draw from it)
        :return: CEM's ``argmax_a Q(s, a)`` (scaled actions) and ``max_a Q(s, a)`` for every observation
        """
        features = q_net.extract_features(obs, q_net.features_extractor)
        batch_size = features.shape[0]
        generator = seeded_generator(features.device) if deterministic else None

        def q_function(state_index: th.Tensor, actions: th.Tensor) -> th.Tensor:
            return min_over_critics(q_net, features[state_index], actions)

        return cem_maximize(q_function, batch_size, self.action_dim, features.device, generator=generator, **self.cem_kwargs)  # type: ignore[arg-type]

    def max_q(self, obs: PyTorchObs, double_q: bool) -> th.Tensor:
        """
        :param obs: Next observations ``s'``
        :param double_q: Evaluate the current iterate's CEM argmax with the frozen previous iterate
        :return: ``max_a' Q(s', a')`` as found by CEM, shape (batch,)
        """
        actions, values = self.cem_argmax(obs, self.q_net)
        if not double_q:
            return values
        # the features without gradient, as q1_forward (the critic's forward() enables it for its own extractor)
        with th.no_grad():
            features = self.q_net_target.extract_features(obs, self.q_net_target.features_extractor)
        return min_over_critics(self.q_net_target, features, actions)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # deterministic=True: the same observations give the same action, as for every other SB3 policy
        return self.cem_argmax(observation, self.q_net, deterministic)[0]


def min_over_critics(q_net: ContinuousCritic | EnsembleCritic, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """:return: ``min_j Q_j(s, a)`` over the critic's networks, from the features of ``s``, shape (batch,)"""
    if isinstance(q_net, EnsembleCritic):
        return q_net.critics(features, actions).min(dim=1).values
    inputs = th.cat([features, actions], dim=1)
    return th.cat([critic(inputs) for critic in q_net.q_networks], dim=1).min(dim=1).values


class ContinuousCnnPolicy(CEMQPolicy):
    """
    CEM policy for image observations; see :class:`CEMQPolicy` for the parameters. The default features extractor is
    ``DQN2013CNN`` (Mnih et al. 2013), as for discrete actions; the critic's ``net_arch`` layers follow it, since
    ``Q(s, a)`` must not be linear in ``a`` for its argmax to lie inside the bounds.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", DQN2013CNN)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class ContinuousMultiInputPolicy(CEMQPolicy):
    """CEM policy for ``Dict`` observations (``CombinedExtractor``); see :class:`CEMQPolicy` for the parameters."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


MlpPolicy = FQIPolicy
# the same alias names pick the continuous counterpart when the action space is a Box
CONTINUOUS_POLICIES: dict[type[BasePolicy], type[BasePolicy]] = {
    FQIPolicy: CEMQPolicy,
    CnnPolicy: ContinuousCnnPolicy,
    MultiInputPolicy: ContinuousMultiInputPolicy,
}


def upgrade_parameters(params: dict[str, dict[str, Any]], policy: BasePolicy) -> dict[str, dict[str, Any]]:
    """
    Zips saved by 0.2.x hold ``n_critics > 1`` as separate networks; the batched module holds each layer of all of
    them as one tensor (member ``j`` at index ``j``). The policy's and the optimizer's states, converted.

    :param params: the ``policy`` and ``policy.optimizer`` state dicts of a zip
    :param policy: the policy they are loaded into
    :return: ``params`` in the layout of ``policy``; unchanged when they are in it already
    """
    state = params.get("policy")
    q_net = getattr(policy, "q_net", None)
    if state is None or not isinstance(q_net, EnsembleQNetwork | EnsembleCritic):
        return params
    n = q_net.n_critics
    layouts = []  # per network: the old members' key prefixes, the new prefix, the extractors' renamed prefixes
    for net in ("q_net", "q_net_target"):
        if isinstance(q_net, EnsembleQNetwork):
            members = [f"{net}.q_net.", *(f"{net}.others.{j}.q_net." for j in range(n - 1))]
            renamed = {f"{net}.others.{j}.features_extractor.": f"{net}.extractors.{j}." for j in range(n - 1)}
            layouts.append((members, f"{net}.q_net.", renamed))
        else:
            layouts.append(([f"{net}.qf{j}." for j in range(n)], f"{net}.qf.", {}))
    if not any(key.startswith(layouts[0][0][1]) for key in state):
        return params  # already batched
    sources: dict[str, list[str]] = {}  # new key -> the old keys it is made of, in the order of the state dict
    for key in state:
        for members, into, renamed in layouts:
            if key.startswith(members[0]):
                name = key[len(members[0]) :]
                sources[into + name] = [prefix + name for prefix in members]
                break
            if any(key.startswith(prefix) for prefix in members[1:]):
                break  # stacked with the first member's key
            old = next((prefix for prefix in renamed if key.startswith(prefix)), None)
            if old is not None:
                sources[renamed[old] + key[len(old) :]] = [key]
                break
        else:
            sources[key] = [key]
    upgraded = dict(params)
    upgraded["policy"] = {key: _stack([state[old] for old in olds]) for key, olds in sources.items()}
    if "policy.optimizer" in params:
        new_names = [name for name, _ in q_net.named_parameters()]
        new_of = {old: new for new, olds in sources.items() for old in olds}
        # the old parameters (not buffers) in their order, as the optimizer saw them
        old_names = [key.removeprefix("q_net.") for key in state if new_of[key].removeprefix("q_net.") in new_names]
        upgraded["policy.optimizer"] = _upgrade_optimizer(params["policy.optimizer"], old_names, new_names, sources)
    return upgraded


def _stack(tensors: list[th.Tensor]) -> th.Tensor:
    return tensors[0] if len(tensors) == 1 else th.stack(tensors)


def _upgrade_optimizer(
    optimizer: dict[str, Any], old_names: list[str], new_names: list[str], sources: dict[str, list[str]]
) -> dict[str, Any]:
    """The optimizer's per-parameter state (Adam's moments) stacked as the parameters are."""
    (group,) = optimizer["param_groups"]  # FQI's optimizer has one group: the Q-network's parameters
    old_index = dict(zip(old_names, group["params"], strict=True))
    state: dict[int, dict[str, Any]] = {}
    for index, name in enumerate(new_names):
        olds = [optimizer["state"].get(old_index[old.removeprefix("q_net.")]) for old in sources["q_net." + name]]
        if all(old is not None for old in olds):
            # the step counts are equal (one optimizer): the first one's
            state[index] = {k: _stack([o[k] for o in olds]) if k != "step" else olds[0][k] for k in olds[0]}  # type: ignore[index]
    return {"state": state, "param_groups": [{**group, "params": list(range(len(new_names)))}]}
