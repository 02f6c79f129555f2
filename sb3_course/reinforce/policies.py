"""REINFORCE policies: a stochastic actor and, only when the value baseline is used, a separate critic V_phi(s)."""

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
    make_proba_distribution,
)
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F
from torch.nn.modules import module as module_hooks

from sb3_course.common.torch_layers import CNN_EXTRACTORS, DQN2013CNN, cnn_extractor_kwargs


class REINFORCEPolicy(BasePolicy):
    """
    Policy of REINFORCE: ``pi_theta(a|s)`` and, with ``value_baseline=True``, a critic ``V_phi(s)`` with its own
    features extractor and its own optimizer (``value_optimizer``), so that regressing the baseline never moves the
    policy's parameters. Without the value baseline no critic is built at all.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule of the policy's optimizer (``lr_schedule(1)`` is the initial value)
    :param net_arch: Hidden layers: a list (actor and critic alike) or ``dict(pi=[...], vf=[...])``; default
        ``[64, 64]``, ``[]`` after a CNN (``DQN2013CNN``, ``NatureCNN``)
    :param activation_fn: Activation function
    :param ortho_init: Orthogonal initialization, as in SB3's A2C/PPO (gain 0.01 on the action layer)
    :param log_std_init: Initial log standard deviation of the Gaussian policy (``Box`` actions)
    :param value_baseline: Build the critic ``V_phi(s)`` and its optimizer
    :param vf_lr_schedule: Learning rate schedule of the critic's optimizer (defaults to ``lr_schedule``)
    :param features_extractor_class: Features extractor, one per network
    :param features_extractor_kwargs: Keyword arguments of the features extractor
    :param normalize_images: Divide image observations by 255
    :param optimizer_class: Optimizer of the actor and of the critic
    :param optimizer_kwargs: Keyword arguments of the optimizer (Adam: ``eps=1e-5`` by default, as SB3)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        value_baseline: bool = False,
        vf_lr_schedule: Schedule | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        if optimizer_kwargs is None:
            optimizer_kwargs = {"eps": 1e-5} if optimizer_class == th.optim.Adam else {}
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            cnn_extractor_kwargs(features_extractor_class, features_extractor_kwargs, normalize_images),
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        if net_arch is None:
            # a CNN's features go straight to the output layers, as in SB3's A2C/PPO
            net_arch = [] if issubclass(features_extractor_class, CNN_EXTRACTORS) else [64, 64]
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.ortho_init = ortho_init
        self.log_std_init = log_std_init
        self.value_baseline = value_baseline
        self.action_dist = make_proba_distribution(action_space)
        self._build(lr_schedule, vf_lr_schedule or lr_schedule)

    def _build(self, lr_schedule: Schedule, vf_lr_schedule: Schedule) -> None:
        pi_arch = self.net_arch["pi"] if isinstance(self.net_arch, dict) else self.net_arch
        vf_arch = self.net_arch["vf"] if isinstance(self.net_arch, dict) else self.net_arch

        self.features_extractor = self.make_features_extractor()
        self.actor = nn.Sequential(*create_mlp(self.features_extractor.features_dim, -1, pi_arch, self.activation_fn))
        latent_dim = pi_arch[-1] if len(pi_arch) > 0 else self.features_extractor.features_dim
        if isinstance(self.action_dist, DiagGaussianDistribution):
            self.action_net, self.log_std = self.action_dist.proba_distribution_net(latent_dim, self.log_std_init)
        else:
            self.action_net = self.action_dist.proba_distribution_net(latent_dim)  # type: ignore[call-arg, assignment]
        module_gains: dict[nn.Module, float] = {
            self.features_extractor: np.sqrt(2),
            self.actor: np.sqrt(2),
            self.action_net: 0.01,
        }
        actor_parameters = list(self.parameters())

        if self.value_baseline:
            self.vf_features_extractor = self.make_features_extractor()
            vf_input_dim = self.vf_features_extractor.features_dim
            self.value_net = nn.Sequential(*create_mlp(vf_input_dim, 1, vf_arch, self.activation_fn))
            module_gains.update({self.vf_features_extractor: np.sqrt(2), self.value_net: np.sqrt(2)})

        if self.ortho_init:
            for module, gain in module_gains.items():
                module.apply(partial(self.init_weights, gain=gain))
            if self.value_baseline:
                # the critic's output layer: gain 1, as SB3's value_net
                self.init_weights(self.value_net[-1], gain=1.0)

        self.optimizer = self.optimizer_class(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        if self.value_baseline:
            self.value_optimizer = self.optimizer_class(  # type: ignore[call-arg]
                self.value_parameters(), lr=vf_lr_schedule(1), **self.optimizer_kwargs
            )

    def actor_parameters(self) -> list[nn.Parameter]:
        """The parameters ``theta`` of ``pi_theta`` (what the policy gradient updates)."""
        return [param for group in self.optimizer.param_groups for param in group["params"]]

    def value_parameters(self) -> list[nn.Parameter]:
        """The parameters ``phi`` of the critic ``V_phi`` (empty without the value baseline)."""
        if not self.value_baseline:
            return []
        return [*self.vf_features_extractor.parameters(), *self.value_net.parameters()]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                ortho_init=self.ortho_init,
                log_std_init=self.log_std_init,
                value_baseline=self.value_baseline,
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                normalize_images=self.normalize_images,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        """
        :param obs: Observation (a tensor, or a dict of tensors)
        :return: the action distribution ``pi_theta(.|s)``
        """
        return self._distribution(self.action_net(self.actor(self.extract_features(obs, self.features_extractor))))

    def _distribution(self, mean_actions: th.Tensor) -> Distribution:
        """:return: the action distribution of the action net's output"""
        if isinstance(self.action_dist, DiagGaussianDistribution):
            return self.action_dist.proba_distribution(mean_actions, self.log_std)
        return self.action_dist.proba_distribution(action_logits=mean_actions)  # type: ignore[call-arg]

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        Sample actions (the rollouts call :meth:`rollout_sampler`'s function instead: the same actions, faster).

        :param obs: Observation
        :param deterministic: Take the mode of the distribution instead of sampling
        :return: actions, shaped as the action space (with a batch dimension)
        """
        return self._actions(self.action_net(self.actor(self.extract_features(obs, self.features_extractor))), deterministic)

    def _actions(self, mean_actions: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """:return: actions sampled from the action net's output, shaped as the action space (with a batch dimension)"""
        if not isinstance(self.action_dist, CategoricalDistribution):
            actions = self._distribution(mean_actions).get_actions(deterministic=deterministic)
            return actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        if deterministic:
            return mean_actions.argmax(dim=-1)
        # Gumbel-max trick: argmax(logits + G), G = -log(Exp(1)), is a sample of Categorical(softmax(logits)),
        # drawn without building a torch Distribution at every step
        return (mean_actions - th.empty_like(mean_actions).exponential_().log()).argmax(dim=-1)

    def rollout_sampler(self) -> Callable[[PyTorchObs], th.Tensor]:
        """
        :meth:`forward` for the steps of one rollout (call it at the rollout's start): the same actions from the same
        random numbers, with the network's layers called as plain functions (``F.linear`` of a ``Linear``'s
        parameters, ``Tensor.flatten`` for a ``Flatten``, any other layer's ``forward``) instead of through
        ``nn.Module.__call__``, whose dispatch of the 8 modules of the MLP policy was close to half of a CartPole-v1
        step's forward (8 envs, one thread: 45 us -> 25 us). That dispatch only runs hooks: with a hook (or a
        compiled module) anywhere in the policy, the function is the policy itself. Hooks added during the rollout
        apply from the next one.

        :return: ``obs -> actions`` (sampled, not deterministic), to be called under ``th.no_grad()``
        """
        if _dispatch_matters(self):
            return self
        layers = [
            *_layer_functions(self.features_extractor),
            *_layer_functions(self.actor),
            *_layer_functions(self.action_net),
        ]
        observation_space, normalize_images = self.observation_space, self.normalize_images

        def sample(obs: PyTorchObs) -> th.Tensor:
            # extract_features: the same preprocessing, then the layers
            features: Any = preprocess_obs(obs, observation_space, normalize_images=normalize_images)
            for layer in layers:
                features = layer(features)
            return self._actions(features)

        return sample

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.get_distribution(observation).get_actions(deterministic=deterministic)

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """
        :param obs: Observations
        :param actions: Actions taken in them
        :return: ``log pi_theta(a|s)`` and the entropy of ``pi_theta(.|s)``, one per observation
        """
        distribution = self.get_distribution(obs)
        return distribution.log_prob(actions), distribution.entropy()

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observations
        :return: ``V_phi(s)``, of shape (batch,)
        """
        if not self.value_baseline:
            raise ValueError("This policy has no critic: it was built with value_baseline=False (baseline != 'value')")
        return self.value_net(self.extract_features(obs, self.vf_features_extractor)).flatten()


def _dispatch_matters(policy: nn.Module) -> bool:
    """Whether ``nn.Module.__call__`` does more than call ``forward`` in some module of ``policy`` (hooks, compiled)."""
    # torch's private registries: one that a later torch renames counts as holding a hook (the safe answer)
    hooks = ("_forward_pre_hooks", "_forward_hooks", "_backward_pre_hooks", "_backward_hooks")
    if any(getattr(module_hooks, "_global" + name, True) for name in hooks):
        return True
    return any(
        any(getattr(module, name, True) for name in hooks) or getattr(module, "_compiled_call_impl", None) is not None
        for module in policy.modules()
    )


def _layer_functions(module: nn.Module) -> list[Callable[[th.Tensor], th.Tensor]]:
    """
    :return: functions that, applied in turn, compute ``module(x)`` for a module without hooks: a ``Sequential``'s
        layers one by one, ``F.linear`` with a ``Linear``'s parameters, ``Tensor.flatten`` for a ``Flatten`` (and the
        ``Flatten`` of a ``FlattenExtractor``), else ``module.forward``
    """
    if type(module) is nn.Sequential:
        return [function for layer in module for function in _layer_functions(layer)]
    if type(module) is FlattenExtractor:
        return _layer_functions(module.flatten)
    if type(module) is nn.Flatten:
        start_dim, end_dim = module.start_dim, module.end_dim
        return [lambda x: x.flatten(start_dim, end_dim)]
    if type(module) is nn.Linear:
        return [partial(F.linear, weight=module.weight, bias=module.bias)]
    return [module.forward]


MlpPolicy = REINFORCEPolicy


class CnnPolicy(REINFORCEPolicy):
    """
    REINFORCE policy for image observations (see :class:`REINFORCEPolicy` for the parameters). The default features
    extractor is ``DQN2013CNN``, the network of Mnih et al. (2013), which is also the one of A3C (Mnih et al. 2016);
    pass ``features_extractor_class=NatureCNN`` for the one of SB3's A2C/PPO.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", DQN2013CNN)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class MultiInputPolicy(REINFORCEPolicy):
    """REINFORCE policy for ``Dict`` observations: ``CombinedExtractor`` (see :class:`REINFORCEPolicy` for the parameters)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
