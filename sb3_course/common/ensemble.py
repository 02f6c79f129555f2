"""
An ensemble of same-shaped MLPs evaluated as one network: each layer holds the weights of every member with a leading
member dimension, so that a forward or backward pass over the ensemble is one batched matmul per layer instead of a
Python loop over networks (the ``VectorizedLinear`` of CORL and EDAC). Speed: docs/benchmarks.md, "One batched pass".
"""

from collections.abc import Mapping, Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy, ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import QNetwork
from torch import nn


class VectorizedLinear(nn.Module):
    """
    ``n`` linear layers as one, from already initialised ``nn.Linear`` layers: each member keeps the initialisation it
    was given (the random numbers of separate networks built in the same order).

    :param linears: the members' layers, all of the same shape
    """

    def __init__(self, linears: Sequence[nn.Linear]):
        super().__init__()
        self.n_members, (self.out_features, self.in_features) = len(linears), linears[0].weight.shape
        # (n, out, in) and (n, out): nn.Linear's layout with a member dimension, so that a member is a plain slice
        self.weight = nn.Parameter(th.stack([linear.weight.detach() for linear in linears]).clone())
        self.bias = nn.Parameter(th.stack([linear.bias.detach() for linear in linears]).clone())

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: ``(n, batch, in)``, one input per member, or ``(batch, in)``, the same input for every member
        :return: ``(n, batch, out)``
        """
        if x.dim() == 2:
            x = x.expand(self.n_members, -1, -1)  # a view: the batched matmul reads the one input n times
        return th.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


def vectorize(members: Sequence[nn.Sequential]) -> nn.Sequential:
    """
    :param members: MLPs of the same architecture (SB3's ``create_mlp`` layers: linear layers and activations)
    :return: one ``nn.Sequential`` whose linear layers are :class:`VectorizedLinear` at the members' indices (so that
        the member ``j`` of ``"0.weight"`` is the ``"0.weight"`` of ``members[j]``), mapping ``(batch, in)`` or
        ``(n, batch, in)`` to ``(n, batch, out)``
    """
    layers: list[nn.Module] = []
    for index, layer in enumerate(members[0]):
        if isinstance(layer, nn.Linear):
            layers.append(VectorizedLinear([member[index] for member in members]))  # type: ignore[misc]
        elif any(True for _ in layer.parameters()) or any(True for _ in layer.buffers()):
            raise ValueError(
                f"Cannot batch the layer {layer} of an ensemble (n_critics > 1): only nn.Linear layers and activations "
                "without parameters or buffers (nn.ReLU, nn.Tanh, ...); with this activation use n_critics=1"
            )
        else:
            layers.append(layer)
    return nn.Sequential(*layers)


def stack_members(state: Mapping[str, th.Tensor], members: Sequence[str], into: str) -> dict[str, th.Tensor]:
    """
    The state dict of separate member MLPs (a 0.2.x zip) in the layout of :func:`vectorize`.

    :param state: a state dict
    :param members: the members' key prefixes, in order (e.g. ``["q_net.q_net.", "q_net.others.0.q_net."]``)
    :param into: the key prefix of the vectorized ``nn.Sequential``
    :return: ``state`` without the members' keys, with the stacked ones (at the first member's position)
    """
    first = members[0]
    converted: dict[str, th.Tensor] = {}
    for key, value in state.items():
        if key.startswith(first):
            name = key[len(first) :]
            converted[into + name] = th.stack([state[prefix + name] for prefix in members])
        elif not any(key.startswith(prefix) for prefix in members):
            converted[key] = value
    return converted


class EnsembleQNetwork(BasePolicy):
    """
    ``n_critics`` Q-networks ``Q_j(s, .)`` (SB3's ``QNetwork``, each with its own features extractor and initialisation)
    in one batched pass; the Q-value is their minimum (Maxmin Q-learning).

    :param net_args: the keyword arguments of each member's ``QNetwork``, in order (members are built one after the
        other, as separate networks would be)
    """

    action_space: spaces.Discrete

    def __init__(self, net_args: Sequence[dict[str, Any]]):
        members = [QNetwork(**args) for args in net_args]
        first = members[0]
        super().__init__(
            first.observation_space,
            first.action_space,
            features_extractor=first.features_extractor,
            normalize_images=first.normalize_images,
        )
        self.n_critics = len(members)
        self.net_arch, self.activation_fn, self.features_dim = first.net_arch, first.activation_fn, first.features_dim
        # an extractor with parameters is each member's own; one without (Flatten) is computed once for all
        has_parameters = any(True for _ in first.features_extractor.parameters())
        self.extractors = nn.ModuleList(member.features_extractor for member in members[1:]) if has_parameters else None
        self.q_net = vectorize([member.q_net for member in members])

    def critics(self, obs: PyTorchObs) -> th.Tensor:
        """:return: every member's ``Q_j(s, .)``, shape (n_critics, batch, n_actions)"""
        features = self.extract_features(obs, self.features_extractor)
        if self.extractors is not None:
            others = [self.extract_features(obs, extractor) for extractor in self.extractors]  # type: ignore[arg-type]
            features = th.stack([features, *others])
        return self.q_net(features)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        return self.critics(obs).min(dim=0).values

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self(observation).argmax(dim=1).reshape(-1)


class EnsembleCritic(BaseModel):
    """
    SB3's ``ContinuousCritic`` (``n_critics`` networks ``Q_j(s, a)`` on one features extractor) with its networks in
    one batched pass.

    :param critic: the critic to take the features extractor and the (initialised) networks from
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(self, critic: ContinuousCritic):
        super().__init__(
            critic.observation_space,
            critic.action_space,
            features_extractor=critic.features_extractor,
            normalize_images=critic.normalize_images,
        )
        self.n_critics = critic.n_critics
        self.qf = vectorize(critic.q_networks)  # type: ignore[arg-type]

    def critics(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """:return: every network's ``Q_j(s, a)`` from the features of ``s``, shape (batch, n_critics)"""
        return self.qf(th.cat([features, actions], dim=1)).squeeze(2).t()

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """:return: as ``ContinuousCritic``: each network's ``Q_j(s, a)``, shape (batch, 1); the features trained"""
        values = self.critics(self.extract_features(obs, self.features_extractor), actions)
        return tuple(values.unsqueeze(2).unbind(1))


def critic_values(q_net: nn.Module, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
    """
    Each network's ``Q_j(s_i, a_i)``, the regression's outputs, of any of the Q-functions of FQI and FQE.

    :param q_net: SB3's ``QNetwork`` or ``ContinuousCritic``, or their batched ensembles
    :param obs: observations
    :param actions: Discrete: action indices (from 0); Box: actions scaled to ``[-1, 1]``
    :return: shape (batch, n_critics)
    """
    if isinstance(q_net, EnsembleQNetwork):
        index = actions.long().reshape(1, -1, 1).expand(q_net.n_critics, -1, 1)
        return q_net.critics(obs).gather(2, index).squeeze(2).t()
    if isinstance(q_net, EnsembleCritic):
        return q_net.critics(q_net.extract_features(obs, q_net.features_extractor), actions.float())
    if isinstance(q_net, ContinuousCritic):
        # forward(), not q1_forward(): the latter computes the features without gradient
        return th.cat(q_net(obs, actions.float()), dim=1)
    return q_net(obs).gather(1, actions.long().reshape(-1, 1))
