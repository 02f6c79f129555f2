"""
The batched ensemble of ``sb3_course.common.ensemble``: ``VectorizedLinear`` / ``vectorize`` against the member MLPs
they are built from (forward passes and gradients, property-based), the same initialisation as separate SB3 networks
built with the same seed, FQI's policies with one and several critics, and FQE's ``n_critics`` (a fit of every
member, the estimate from the minimum). FQE's bad ``n_critics`` values: test_bad_input.py; 0.2.x zips:
test_fqi_saved_zip.py.
"""

from typing import Any

import numpy as np
import pytest
import torch as th
from helpers.datasets import BOX_2D, DISCRETE_3, OBS_SPACE_2D, ROWS, hand_made_buffer, hand_made_fqi
from helpers.networks import FlattenBatchNormDropoutExtractor
from hypothesis import given
from hypothesis import strategies as st
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.utils import ConstantSchedule
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_course import FQE
from sb3_course.common.ensemble import EnsembleCritic, EnsembleQNetwork, VectorizedLinear, vectorize
from sb3_course.fqi.policies import CEMQPolicy, FQIPolicy

OBS = th.tensor([row[0] for row in ROWS], dtype=th.float32)  # (6, 2)
# observations far out of the dataset's [-1, 1]: near it the output biases decide, and one member is the lowest
# everywhere; out here the members cross, and the minimum is no single member's
WIDE = 5.0 * th.randn(64, 2, generator=th.Generator().manual_seed(0))
# small CEM searches: the policies are only built and queried
CEM = dict(cem_population=8, cem_iterations=2)


def members_and_inputs(n: int, sizes: list[int], batch: int, seed: int) -> tuple[list[nn.Sequential], th.Tensor]:
    """``n`` SB3 MLPs (``create_mlp``, Tanh) of layer sizes ``sizes`` (in, hidden..., out), and one input per member."""
    th.manual_seed(seed)
    members = [nn.Sequential(*create_mlp(sizes[0], sizes[-1], sizes[1:-1], nn.Tanh)) for _ in range(n)]
    return members, th.randn(n, batch, sizes[0])


# n members, (in, hidden..., out) with 0 to 2 hidden layers, the batch, the seed
ENSEMBLES = dict(
    n=st.integers(1, 4),
    sizes=st.lists(st.integers(1, 6), min_size=2, max_size=4),
    batch=st.integers(1, 5),
    seed=st.integers(0, 2**16),
)


@given(**ENSEMBLES)
def test_vectorize_forward_is_each_members_forward(n, sizes, batch, seed):
    """A shared ``(batch, in)`` input and a per-member ``(n, batch, in)`` one: member ``j`` of the output is its own."""
    members, inputs = members_and_inputs(n, sizes, batch, seed)
    ensemble = vectorize(members)
    linears = [layer for layer in ensemble if isinstance(layer, VectorizedLinear)]
    assert len(linears) == len(sizes) - 1 and all(layer.n_members == n for layer in linears)
    with th.no_grad():
        shared, per_member = ensemble(inputs[0]), ensemble(inputs)
        assert shared.shape == per_member.shape == (n, batch, sizes[-1])
        for j, member in enumerate(members):
            th.testing.assert_close(shared[j], member(inputs[0]), rtol=1e-5, atol=1e-6)
            th.testing.assert_close(per_member[j], member(inputs[j]), rtol=1e-5, atol=1e-6)


@given(**ENSEMBLES)
def test_vectorize_gradient_is_the_stacked_members_gradients(n, sizes, batch, seed):
    """The gradient of the sum of the members' losses w.r.t. each stacked weight and bias: the members' own, stacked."""
    members, inputs = members_and_inputs(n, sizes, batch, seed)
    targets = th.randn(n, batch, sizes[-1])
    ensemble = vectorize(members)
    ((ensemble(inputs) - targets) ** 2).mean(dim=(1, 2)).sum().backward()
    # the ensemble holds copies: its backward pass leaves the members' parameters alone
    assert all(parameter.grad is None for member in members for parameter in member.parameters())
    for j, member in enumerate(members):
        ((member(inputs[j]) - targets[j]) ** 2).mean().backward()
    for index, layer in enumerate(ensemble):
        if isinstance(layer, VectorizedLinear):
            for name in ("weight", "bias"):
                expected = th.stack([getattr(member[index], name).grad for member in members])
                th.testing.assert_close(getattr(layer, name).grad, expected, rtol=1e-5, atol=1e-6)


def test_vectorized_linear_keeps_its_members_layout():
    """Weights ``(n, out, in)``, biases ``(n, out)``, member ``j`` a plain slice: a copy, not the members' storage."""
    th.manual_seed(0)
    linears = [nn.Linear(3, 2) for _ in range(4)]
    layer = VectorizedLinear(linears)
    assert layer.weight.shape == (4, 2, 3) and layer.bias.shape == (4, 2)
    assert "n_members=4, in_features=3, out_features=2" in repr(layer)
    for j, linear in enumerate(linears):
        assert th.equal(layer.weight[j], linear.weight) and th.equal(layer.bias[j], linear.bias)
    with th.no_grad():
        layer.weight.zero_()
    assert all(linear.weight.abs().sum() > 0 for linear in linears)


@pytest.mark.parametrize(
    "layer, name",
    [
        (nn.LayerNorm(4), "LayerNorm"),
        (nn.BatchNorm1d(4), "BatchNorm1d"),
        (nn.PReLU(), "PReLU"),
        (nn.BatchNorm1d(4, affine=False), "BatchNorm1d"),  # buffers only
    ],
    ids=["LayerNorm", "BatchNorm1d", "PReLU", "BatchNorm1d-buffers-only"],
)
@pytest.mark.parametrize("first", [False, True], ids=["after-linear", "first"])
def test_vectorize_refuses_layers_with_parameters(layer, name, first):
    """
    A layer with parameters or buffers other than ``nn.Linear`` (first or after a linear one): a ValueError naming it
    and what works instead.
    """
    layers = [layer, nn.Linear(4, 2)] if first else [nn.Linear(3, 4), layer, nn.Linear(4, 2)]
    with pytest.raises(ValueError, match=rf"Cannot batch the layer {name}\(.*use n_critics=1"):
        vectorize([nn.Sequential(*layers), nn.Sequential(*layers)])


# ---- the same initialisation as separate networks -------------------------------------------------------------------


def q_net_args(n: int, extractor_class: type[BaseFeaturesExtractor]) -> list[dict[str, Any]]:
    """The keyword arguments of ``n`` QNetworks, each with its own features extractor."""
    args = []
    for _ in range(n):
        extractor = extractor_class(OBS_SPACE_2D)
        space = dict(observation_space=OBS_SPACE_2D, action_space=DISCRETE_3)
        args.append(dict(space, features_extractor=extractor, features_dim=extractor.features_dim, net_arch=[5, 4]))
    return args


def assert_members_equal(ensemble: nn.Sequential, members: list[nn.Module]) -> None:
    """Every ``VectorizedLinear`` of ``ensemble`` holds, at index ``j``, exactly the layer of ``members[j]``."""
    linears = [index for index, layer in enumerate(ensemble) if isinstance(layer, VectorizedLinear)]
    assert len(linears) == 3  # two hidden layers and the output
    for index in linears:
        for j, member in enumerate(members):
            assert th.equal(ensemble[index].weight[j], member[index].weight)  # type: ignore[index]
            assert th.equal(ensemble[index].bias[j], member[index].bias)  # type: ignore[index]


@pytest.mark.parametrize("extractor_class", [FlattenExtractor, FlattenBatchNormDropoutExtractor])
@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("seed", [0, 7])
def test_ensemble_q_network_is_initialised_as_separate_q_networks(n, seed, extractor_class):
    """
    ``EnsembleQNetwork`` from ``n`` arg dicts: member ``j`` has exactly the weights of the ``j``-th of ``n`` QNetworks
    built one after the other with the same seed, and (eval mode) the same ``Q_j(s, .)``; an extractor with parameters
    is each member's own.
    """
    args = q_net_args(n, extractor_class)
    th.manual_seed(seed)
    ensemble = EnsembleQNetwork(args)
    th.manual_seed(seed)
    separate = [QNetwork(**arg) for arg in args]
    assert ensemble.n_critics == n
    assert_members_equal(ensemble.q_net, [q_net.q_net for q_net in separate])
    # the members differ from each other (the check above can fail)
    assert not th.equal(ensemble.q_net[0].weight[0], ensemble.q_net[0].weight[1])  # type: ignore[index]
    if extractor_class is FlattenExtractor:
        assert ensemble.extractors is None
    else:
        assert ensemble.extractors is not None
        assert [*ensemble.extractors] == [arg["features_extractor"] for arg in args[1:]]
        with th.no_grad():  # distinct batch-norm statistics per member: each member reads its own extractor
            for j, arg in enumerate(args):
                arg["features_extractor"].batch_norm.running_mean.fill_(0.1 * j)
    ensemble.set_training_mode(False)
    with th.no_grad():
        critics = ensemble.critics(OBS)
        assert critics.shape == (n, len(OBS), 3)
        for j, q_net in enumerate(separate):
            q_net.set_training_mode(False)
            th.testing.assert_close(critics[j], q_net(OBS), rtol=1e-5, atol=1e-6)
        th.testing.assert_close(ensemble(OBS), critics.min(dim=0).values)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("seed", [0, 7])
def test_fqi_policy_is_initialised_as_separate_q_networks(n, seed):
    """``FQIPolicy(n_critics=n)``'s Q-network: the weights of ``n`` QNetworks built one after the other, same seed."""
    th.manual_seed(seed)
    policy = FQIPolicy(OBS_SPACE_2D, DISCRETE_3, ConstantSchedule(1e-3), net_arch=[5, 4], n_critics=n)
    th.manual_seed(seed)
    separate = [QNetwork(**arg) for arg in q_net_args(n, FlattenExtractor)]
    assert isinstance(policy.q_net, EnsembleQNetwork)
    assert_members_equal(policy.q_net.q_net, [q_net.q_net for q_net in separate])


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("seed", [0, 7])
def test_cem_policy_critic_is_initialised_as_sb3_continuous_critic(n, seed):
    """
    ``CEMQPolicy(n_critics=n)``'s ``EnsembleCritic``: exactly the networks of SB3's ``ContinuousCritic(n_critics=n)``
    built with the same seed, and the same ``Q_j(s, a)``.
    """
    th.manual_seed(seed)
    policy = CEMQPolicy(OBS_SPACE_2D, BOX_2D, ConstantSchedule(1e-3), net_arch=[5, 4], n_critics=n, **CEM)
    th.manual_seed(seed)
    extractor = FlattenExtractor(OBS_SPACE_2D)
    critic = ContinuousCritic(OBS_SPACE_2D, BOX_2D, [5, 4], extractor, 2, n_critics=n, share_features_extractor=False)
    assert isinstance(policy.q_net, EnsembleCritic) and policy.q_net.n_critics == n
    assert_members_equal(policy.q_net.qf, list(critic.q_networks))
    assert not th.equal(policy.q_net.qf[0].weight[0], policy.q_net.qf[0].weight[1])  # type: ignore[index]
    actions = th.rand(len(OBS), 2) * 2.0 - 1.0
    with th.no_grad():
        expected = th.cat(critic(OBS, actions), dim=1)
        th.testing.assert_close(th.cat(policy.q_net(OBS, actions), dim=1), expected, rtol=1e-5, atol=1e-6)
        th.testing.assert_close(policy.q_net.critics(OBS, actions), expected, rtol=1e-5, atol=1e-6)


# ---- FQI's policies -------------------------------------------------------------------------------------------------


def fqi_model(kind: str, n_critics: int) -> Any:
    """The offline FQI on the hand-made dataset, one hidden layer, ``n_critics`` Q-networks."""
    if kind == "discrete":
        return hand_made_fqi(DISCRETE_3, policy_kwargs=dict(net_arch=[8], n_critics=n_critics))
    return hand_made_fqi(BOX_2D, policy_kwargs=dict(net_arch=[8], n_critics=n_critics, **CEM))


@pytest.mark.parametrize(
    "kind, n_critics, expected",
    [
        ("discrete", 1, QNetwork),
        ("discrete", 3, EnsembleQNetwork),
        ("box", 1, ContinuousCritic),
        ("box", 3, EnsembleCritic),
    ],
)
def test_fqi_q_network_class(kind, n_critics, expected):
    """n_critics=1: SB3's own QNetwork / ContinuousCritic; 3: the batched ensemble; both fit and predict."""
    model = fqi_model(kind, n_critics)
    for q_net in (model.policy.q_net, model.policy.q_net_target):
        assert type(q_net) is expected
    model.learn(3)  # one iteration of 3 gradient steps
    actions, _ = model.predict(OBS.numpy(), deterministic=True)
    assert actions.shape == ((6,) if kind == "discrete" else (6, 2))
    assert all(model.action_space.contains(action) for action in actions)


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqi_q_values_are_the_min_over_critics(kind):
    """FQI's Q-value with n_critics=3 is the minimum over ``policy.q_net.critics``, which differs from each member's."""
    policy = fqi_model(kind, 3).policy
    with th.no_grad():
        if kind == "discrete":
            critics = policy.q_net.critics(WIDE)  # (3, batch, n_actions)
            values, expected = policy.q_values(WIDE), critics.min(dim=0).values
            actions = np.arange(len(WIDE)) % 3
            from_env = policy.action_value(WIDE.numpy(), actions)
            np.testing.assert_allclose(from_env, expected.numpy()[np.arange(len(WIDE)), actions], rtol=1e-6)
        else:
            actions = th.rand(len(WIDE), 2, generator=th.Generator().manual_seed(1)) * 2.0 - 1.0
            critics = policy.q_net.critics(WIDE, actions).t()  # (3, batch)
            values, expected = policy.q_value(WIDE, actions), critics.min(dim=0).values
            from_env = policy.action_value(WIDE.numpy(), policy.unscale_action(actions.numpy()))
            np.testing.assert_allclose(from_env, expected.numpy(), rtol=1e-5, atol=1e-6)
    th.testing.assert_close(values, expected)
    assert all(not th.allclose(expected, member) for member in critics)


# ---- FQE's n_critics ------------------------------------------------------------------------------------------------


def make_fqe(kind: str, n_critics: int) -> FQE:
    """FQE of the hand-made FQI on its dataset: a short fit, one hidden layer."""
    action_space: Any = DISCRETE_3 if kind == "discrete" else BOX_2D
    model = hand_made_fqi(action_space, policy_kwargs=dict(net_arch=[]) if kind == "discrete" else dict(net_arch=[], **CEM))
    fit: dict[str, Any] = dict(gamma=0.9, n_iterations=2, gradient_steps=5, batch_size=4, learning_rate=1e-2, seed=0)
    return FQE(model, hand_made_buffer(action_space), net_arch=[8], n_critics=n_critics, **fit)


@pytest.mark.parametrize(
    "kind, n_critics, expected",
    [
        ("discrete", 1, QNetwork),
        ("discrete", 2, EnsembleQNetwork),
        ("box", 1, ContinuousCritic),
        ("box", 2, EnsembleCritic),
    ],
)
def test_fqe_q_network_class(kind, n_critics, expected):
    """n_critics=1 (the default too): SB3's own QNetwork / ContinuousCritic, one network; 2: the batched ensemble."""
    fqe = make_fqe(kind, n_critics)
    assert type(fqe.q_net) is expected
    if n_critics == 1:
        assert kind == "discrete" or fqe.q_net.n_critics == 1  # type: ignore[union-attr]
        model, buffer = fqe.model, fqe.buffer
        assert type(FQE(model, buffer, n_iterations=1, net_arch=[8]).q_net) is expected  # the default


def member_weights(fqe: FQE) -> dict[str, th.Tensor]:
    """Every stacked weight and bias of FQE's ensemble, copied."""
    return {name: value.detach().clone() for name, value in fqe.q_net.named_parameters()}


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqe_ensemble_fits_every_member_and_estimates_the_min(kind):
    """
    FQE with n_critics=2: the fit changes every layer of both members; ``q_values`` and the estimate (the mean of
    ``V(s)`` over the episode starts) are those of ``min_j Q_j``, not of one member.
    """
    fqe = make_fqe(kind, 2)
    before = member_weights(fqe)
    assert set(before) == (
        {f"q_net.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")}
        if kind == "discrete"
        else {f"qf.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")}
    )
    result = fqe.fit()
    after = member_weights(fqe)
    changed = {(name, j) for name, value in after.items() for j in range(2) if not th.equal(value[j], before[name][j])}
    assert changed == {(name, j) for name in after for j in range(2)}
    starts = fqe.data.observations[fqe.starts]
    assert result.value == pytest.approx(float(fqe.state_values(starts).mean()), abs=1e-6)
    # V(s) and Q(s, a) of min_j Q_j, on observations where no member is the lowest everywhere
    obs = WIDE.numpy()
    policy = fqe.policy_of(obs)
    with th.no_grad():
        if kind == "discrete":
            critics = fqe.q_net.critics(WIDE)  # type: ignore[union-attr]  # (2, batch, n_actions)
            actions = np.arange(len(obs)) % 3
            q_members = critics[:, np.arange(len(obs)), actions]
            v_members = (critics * th.as_tensor(policy)).sum(dim=2)  # each member's own V_j
            v = (critics.min(dim=0).values * th.as_tensor(policy)).sum(dim=1)
        else:
            # the policy's deterministic action: Q_j(s, pi(s)) is each member's V_j
            q_members = v_members = fqe.q_net.critics(WIDE, th.as_tensor(policy[:, 0])).t()  # type: ignore[union-attr]
            actions = fqe.model.policy.unscale_action(policy[:, 0])
            v = v_members.min(dim=0).values
    np.testing.assert_allclose(fqe.state_values(obs), v.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(fqe.q_values(obs, actions), q_members.min(dim=0).values.numpy(), rtol=1e-5, atol=1e-6)
    # each member alone gives other values (the checks above can fail)
    assert all(not th.allclose(v, member) for member in v_members)
    assert all(not th.allclose(q_members.min(dim=0).values, member) for member in q_members)
