"""
FQI's frozen targets against values worked out by hand: a hand-made dataset (terminal and truncated transitions),
linear Q-functions with known weights, double Q-learning on and off, frozen targets within an iteration, the previous
iterate kept as ``q_net_target``, re-initialisation, and the minibatch sampler. (The train / eval mode of each pass:
test_train_eval_mode.py.)
"""

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.datasets import BOX_2D as BOX
from helpers.datasets import BOX_ACTIONS, ROWS, hand_made_fqi
from helpers.datasets import DISCRETE_3 as DISCRETE
from helpers.envs import NeverEndingEnv
from helpers.networks import set_linear as set_layer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch import nn

import sb3_course.fqi.fqi as fqi_module
from sb3_course import FQI
from sb3_course.common.targets import frozen_targets
from sb3_course.common.transitions import sample_minibatches
from sb3_course.offline.fqe import FQE

GAMMA = 0.9

TERMINATED = np.array([0, 1, 0, 0, 0, 1], dtype=np.float32)

W = np.array([[1.0, -2.0], [0.5, 3.0], [-1.5, 0.25]], dtype=np.float32)

B = np.array([0.1, -0.2, 0.3], dtype=np.float32)

W_TARGET = np.array([[-2.0, 1.0], [0.0, -1.0], [4.0, 2.0]], dtype=np.float32)

B_TARGET = np.array([1.0, 0.0, -1.0], dtype=np.float32)

# continuous critic Q(s, a) = w_s . s + w_a . a + b on scaled actions
WC = np.array([0.5, -1.0, 2.0, -3.0], dtype=np.float32)

BC = np.float32(0.4)

WC_TARGET = np.array([1.0, 1.0, -1.0, 0.5], dtype=np.float32)

BC_TARGET = np.float32(-0.3)


def make_model(action_space: spaces.Space, n_envs: int = 1, **kwargs: Any) -> FQI:
    """Offline FQI on the hand-made dataset; linear Q-functions (no hidden layer), whose weights are set by hand."""
    return hand_made_fqi(action_space, n_envs, gamma=GAMMA, **kwargs)


def linear_layer(q_net: Any) -> nn.Linear:
    layer = q_net.q_networks[0][0] if hasattr(q_net, "q_networks") else q_net.q_net[0]
    assert isinstance(layer, nn.Linear)
    return layer


def set_linear(q_net: nn.Module, weight: np.ndarray, bias: np.ndarray) -> None:
    set_layer(linear_layer(q_net), weight, bias)


def next_obs() -> np.ndarray:
    return np.array([row[3] for row in ROWS], dtype=np.float32)


def rewards() -> np.ndarray:
    return np.array([row[2] for row in ROWS], dtype=np.float32)


def discrete_expected(double_q: bool) -> np.ndarray:
    q_next = next_obs() @ W.T + B
    if double_q:
        greedy = q_next.argmax(axis=1)
        bootstrap = (next_obs() @ W_TARGET.T + B_TARGET)[np.arange(len(ROWS)), greedy]
    else:
        bootstrap = q_next.max(axis=1)
    return rewards() + GAMMA * (1.0 - TERMINATED) * bootstrap


def box_expected(double_q: bool) -> np.ndarray:
    # a linear Q is maximal over [-1, 1]^2 at the corner sign(w_a)
    corner = np.sign(WC[2:])
    if double_q:
        bootstrap = next_obs() @ WC_TARGET[:2] + corner @ WC_TARGET[2:] + BC_TARGET
    else:
        bootstrap = next_obs() @ WC[:2] + np.abs(WC[2:]).sum() + BC
    return rewards() + GAMMA * (1.0 - TERMINATED) * bootstrap


def set_known_weights(model: FQI) -> None:
    if isinstance(model.action_space, spaces.Discrete):
        set_linear(model.policy.q_net, W, B)
        set_linear(model.policy.q_net_target, W_TARGET, B_TARGET)
    else:
        set_linear(model.policy.q_net, WC, BC)
        set_linear(model.policy.q_net_target, WC_TARGET, BC_TARGET)


def test_transitions_mask_termination_not_truncation():
    model = make_model(DISCRETE)
    data = model.transitions()
    assert len(data) == len(ROWS)
    np.testing.assert_array_equal(data.terminated, TERMINATED)
    np.testing.assert_array_equal(data.rewards, rewards())
    np.testing.assert_array_equal(data.next_observations, next_obs())
    np.testing.assert_array_equal(data.actions.ravel(), [row[1] for row in ROWS])


@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_targets_by_hand(kind, double_q):
    """y = r + gamma (1 - terminated) max_a' Q(s', a'); double Q: the target net at the argmax of q_net."""
    action_space = DISCRETE if kind == "discrete" else BOX
    model = make_model(action_space, double_q=double_q)
    set_known_weights(model)
    targets = model.compute_targets(model.transitions())
    assert isinstance(targets, th.Tensor) and targets.shape == (len(ROWS),)
    expected = discrete_expected(double_q) if kind == "discrete" else box_expected(double_q)
    np.testing.assert_allclose(targets.numpy(), expected, rtol=1e-5, atol=1e-5)
    # the check can fail: the two estimators differ on this data, and truncation is not termination
    other = discrete_expected(not double_q) if kind == "discrete" else box_expected(not double_q)
    assert not np.allclose(targets.numpy(), other, atol=1e-3)
    treated_as_terminal = rewards()[2]
    assert abs(targets[2].item() - treated_as_terminal) > 0.1


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_targets_in_chunks_and_vectorized_buffer(kind):
    """A 2-env buffer flattens consistently; a target pass in chunks of 1 to 2 states gives the same targets."""
    action_space = DISCRETE if kind == "discrete" else BOX
    expected = discrete_expected(False) if kind == "discrete" else box_expected(False)
    chunked = dict(target_batch_size=2 * 64) if kind == "box" else dict(target_batch_size=1)
    for n_envs, extra in [(2, {}), (1, chunked), (2, chunked)]:
        model = make_model(action_space, n_envs=n_envs, **extra)
        set_known_weights(model)
        data = model.transitions()
        # the (step, env) rows of the buffer, flattened in the order they were added
        np.testing.assert_array_equal(data.next_observations, next_obs())
        np.testing.assert_array_equal(data.terminated, TERMINATED)
        np.testing.assert_allclose(model.compute_targets(data).numpy(), expected, rtol=1e-5, atol=1e-5)


def test_q_value_of_stored_actions():
    """The regression's Q_phi(s_i, a_i): the chosen output (discrete) or the critic at the scaled action (Box)."""
    obs = th.as_tensor(np.array([row[0] for row in ROWS], dtype=np.float32))
    model = make_model(DISCRETE)
    set_known_weights(model)
    actions = th.as_tensor([[row[1]] for row in ROWS])
    expected = (obs.numpy() @ W.T + B)[np.arange(len(ROWS)), actions.numpy().ravel()]
    with th.no_grad():
        np.testing.assert_allclose(model.policy.q_value(obs, actions).numpy(), expected, rtol=1e-6)
    model = make_model(BOX)
    set_known_weights(model)
    scaled = th.as_tensor(np.array(BOX_ACTIONS, dtype=np.float32))
    with th.no_grad():
        values = model.policy.q_value(obs, scaled).numpy()
    np.testing.assert_allclose(values, obs.numpy() @ WC[:2] + scaled.numpy() @ WC[2:] + BC, rtol=1e-5, atol=1e-6)


class Spy:
    """Wraps FQI's sampler and target pass: records every regression step's targets and the nets at that moment."""

    def __init__(self, model: FQI, monkeypatch: pytest.MonkeyPatch):
        self.model = model
        self.targets: list[th.Tensor] = []
        self.target_ids: list[int] = []
        self.q_net_at_step: list[dict[str, th.Tensor]] = []
        self.q_net_target_at_step: list[dict[str, th.Tensor]] = []
        self.optimizer_state_sizes: list[int] = []
        self.compute_calls = 0
        minibatches, compute_targets = fqi_module.sample_minibatches, model.compute_targets

        def spy_minibatches(data, targets, *args):
            # recorded just before each regression step, with the whole dataset's targets it draws from
            for obs, actions, minibatch_targets in minibatches(data, targets, *args):
                assert th.isin(minibatch_targets, targets).all()
                self.targets.append(targets.clone())
                self.target_ids.append(id(targets))
                self.q_net_at_step.append(state(model.policy.q_net))
                self.q_net_target_at_step.append(state(model.policy.q_net_target))
                self.optimizer_state_sizes.append(len(model.policy.optimizer.state))
                yield obs, actions, minibatch_targets

        def spy_compute_targets(data):
            self.compute_calls += 1
            return compute_targets(data)

        monkeypatch.setattr(fqi_module, "sample_minibatches", spy_minibatches)
        model.compute_targets = spy_compute_targets  # type: ignore[method-assign]


def state(module: nn.Module) -> dict[str, th.Tensor]:
    return {name: tensor.detach().clone() for name, tensor in module.state_dict().items()}


def same_state(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return set(a) == set(b) and all(th.equal(a[name], b[name]) for name in a)


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_targets_frozen_during_an_iteration(kind, monkeypatch):
    """Targets are computed once per iteration; the S steps regress on the very same values while q_net moves."""
    action_space = DISCRETE if kind == "discrete" else BOX
    model = make_model(action_space, gradient_steps=5, learning_rate=0.1)
    spy = Spy(model, monkeypatch)
    model.learn(3 * 5)  # offline: 3 iterations of 5 gradient steps
    assert spy.compute_calls == 3
    assert len(spy.targets) == 15
    for iteration in range(3):
        steps = range(5 * iteration, 5 * iteration + 5)
        assert len({spy.target_ids[step] for step in steps}) == 1
        for step in steps:
            assert th.equal(spy.targets[step], spy.targets[5 * iteration])
        # q_net moved during the steps, the targets did not
        assert not same_state(spy.q_net_at_step[steps[0]], spy.q_net_at_step[steps[-1]])
    # and they change from one iteration to the next (the new iterate is used)
    assert not th.allclose(spy.targets[0], spy.targets[5])
    assert not th.allclose(spy.targets[5], spy.targets[10])


def test_targets_use_the_previous_iterate(monkeypatch):
    """During iteration k, q_net_target is the iterate at the end of k - 1 and the targets are its own (max over it)."""
    model = make_model(DISCRETE, gradient_steps=4, learning_rate=0.1)
    set_known_weights(model)
    spy = Spy(model, monkeypatch)
    before = state(model.policy.q_net)
    model.learn(4 * 3)
    data = model.transitions()
    terminated = th.as_tensor(data.terminated)
    for step, targets in enumerate(spy.targets):
        previous = spy.q_net_target_at_step[step]
        # q_net_target is frozen within an iteration
        assert same_state(previous, spy.q_net_target_at_step[4 * (step // 4)])
        layer = nn.Linear(2, 3)
        layer.load_state_dict({"weight": previous["q_net.0.weight"], "bias": previous["q_net.0.bias"]})
        with th.no_grad():
            bootstrap = layer(th.as_tensor(data.next_observations)).max(dim=1).values
        expected = th.as_tensor(data.rewards) + GAMMA * (1 - terminated) * bootstrap
        th.testing.assert_close(targets, expected, rtol=1e-5, atol=1e-5)
    # the first iteration's previous iterate is the initial q_net (not the hand-set W_TARGET)
    assert same_state(spy.q_net_target_at_step[0], before)
    # and each iteration starts from the end of the previous one
    for iteration in (1, 2):
        assert same_state(spy.q_net_target_at_step[4 * iteration], spy.q_net_at_step[4 * iteration])


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_q_net_target_is_the_pre_iteration_q_net(kind):
    action_space = DISCRETE if kind == "discrete" else BOX
    model = make_model(action_space, gradient_steps=4, learning_rate=0.1)
    set_known_weights(model)  # q_net and q_net_target differ before the iteration
    before = state(model.policy.q_net)
    model.learn(4)  # one iteration
    assert same_state(state(model.policy.q_net_target), before)
    assert not same_state(state(model.policy.q_net), before)
    assert model._n_iterations == 1


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_iterate_averaging(kind):
    """With iterate_averaging=beta the new iterate is beta * Q_k + (1 - beta) * (the fit), parameter by parameter."""
    action_space = DISCRETE if kind == "discrete" else BOX
    fits = {}
    for beta in (0.0, 0.75):
        model = make_model(action_space, gradient_steps=4, learning_rate=0.1, iterate_averaging=beta, seed=3)
        set_known_weights(model)
        before = state(model.policy.q_net)
        model.learn(4)  # one iteration: the same fit for both betas (same seed, same start)
        fits[beta] = state(model.policy.q_net)
    assert not same_state(fits[0.0], before)
    for name, value in fits[0.75].items():
        th.testing.assert_close(value, 0.75 * before[name] + 0.25 * fits[0.0][name])


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_n_critics_targets_are_the_min(kind):
    """With n_critics=2 the targets maximise the min of the two Q-networks, and the fit regresses each on them."""
    if kind == "discrete":
        model = make_model(DISCRETE, policy_kwargs=dict(net_arch=[], n_critics=2))
        set_layer(model.policy.q_net.q_net[0], W, B, member=0)
        set_layer(model.policy.q_net.q_net[0], W_TARGET, B_TARGET, member=1)
        q_next = np.minimum(next_obs() @ W.T + B, next_obs() @ W_TARGET.T + B_TARGET)
        expected = rewards() + GAMMA * (1.0 - TERMINATED) * q_next.max(axis=1)
        # the check can fail: the max of either network alone differs on this data
        assert not np.allclose(expected, discrete_expected(False), atol=1e-3)
    else:
        model = make_model(BOX, policy_kwargs=dict(net_arch=[], cem_initial_std=3.0, cem_population=64, n_critics=2))
        set_layer(model.policy.q_net.qf[0], WC, BC, member=0)
        set_layer(model.policy.q_net.qf[0], WC, BC - 1.0, member=1)  # the second critic is the lower one everywhere
        expected = box_expected(False) - GAMMA * (1.0 - TERMINATED)
    targets = model.compute_targets(model.transitions())
    np.testing.assert_allclose(targets.numpy(), expected, rtol=1e-5, atol=1e-5)
    before = state(model.policy.q_net)
    model.learn(3)
    after = state(model.policy.q_net)
    assert set(after) == ({"q_net.0.weight", "q_net.0.bias"} if kind == "discrete" else {"qf.0.weight", "qf.0.bias"})
    # each network of the ensemble (index 0 of every batched tensor: member 0) is regressed
    changed = {(name, j) for name, value in after.items() for j in range(2) if not th.equal(value[j], before[name][j])}
    assert changed == {(name, j) for name in after for j in range(2)}


@pytest.mark.parametrize("kind", ["discrete", "box"])
@pytest.mark.parametrize("reset_each_iteration", [False, True])
def test_reset_each_iteration(kind, reset_each_iteration, monkeypatch):
    """With reset_each_iteration the fit starts from fresh weights and a fresh optimizer; otherwise from the iterate."""
    action_space = DISCRETE if kind == "discrete" else BOX
    model = make_model(action_space, gradient_steps=3, reset_each_iteration=reset_each_iteration, learning_rate=0.1)
    spy = Spy(model, monkeypatch)
    model.learn(3 * 3)
    for iteration in range(3):
        first = 3 * iteration
        starts_from_previous = same_state(spy.q_net_at_step[first], spy.q_net_target_at_step[first])
        assert starts_from_previous != reset_each_iteration
        if iteration > 0:
            assert (spy.optimizer_state_sizes[first] == 0) == reset_each_iteration
    if reset_each_iteration:
        # every re-initialisation is a new draw
        assert not same_state(spy.q_net_at_step[0], spy.q_net_at_step[3])
    # the targets are still those of the previous (fitted) iterate, not of the fresh weights
    assert not th.allclose(spy.targets[3], spy.targets[6])


@pytest.mark.parametrize("double_q", [False, True])
def test_truncation_bootstraps_infinite_horizon(double_q):
    """
    An env that never terminates, reward 1, cut by TimeLimit every 5 steps: Q must reach 1 / (1 - gamma) = 2 for
    gamma = 0.5, within 0.01 (treating the cuts as terminal would give 1 / (1 - 0.5 * 0.8) = 1.67).
    """

    model = FQI(
        "MlpPolicy",
        gym.wrappers.TimeLimit(NeverEndingEnv(), max_episode_steps=5),
        gamma=0.5,
        learning_rate=0.05,
        train_freq=50,
        n_iterations=10,
        gradient_steps=20,
        batch_size=32,
        double_q=double_q,
        buffer_size=100,
        policy_kwargs=dict(net_arch=[]),
        device="cpu",
        seed=0,
    )
    model.learn(100)
    buffer = model.replay_buffer
    assert buffer.timeouts[: buffer.size()].sum() == 20 and buffer.dones[: buffer.size()].sum() == 20
    np.testing.assert_allclose(model.q_values(np.zeros((1, 1), dtype=np.float32)), [[2.0, 2.0]], atol=0.01)
    assert model.logger.name_to_value["train/target_mean"] == pytest.approx(2.0, abs=0.01)


def test_minibatches_gathered_in_blocks_are_the_per_step_draws(monkeypatch):
    """Gathering many steps' minibatches at once draws exactly what one draw per step would (same RNG stream)."""
    import sb3_course.common.transitions as dataset_module

    model = make_model(DISCRETE, gradient_steps=7, batch_size=4)
    data = model.transitions()
    targets = model.compute_targets(data)

    def draw(block_bytes: int) -> list[tuple[Any, th.Tensor, th.Tensor]]:
        monkeypatch.setattr(dataset_module, "BLOCK_BYTES", block_bytes)
        np.random.seed(0)
        return list(sample_minibatches(data, targets, 4, 7, model._to_tensor))

    one_per_block, all_in_one = draw(1), draw(2**30)
    assert len(one_per_block) == len(all_in_one) == 7
    np.random.seed(0)
    for step, (obs, actions, minibatch_targets) in enumerate(all_in_one):
        indices = np.random.randint(0, len(data), size=4)  # what a per-step draw would pick
        assert th.equal(obs, th.as_tensor(data.observations[indices]))
        assert th.equal(actions, th.as_tensor(data.actions[indices]))
        assert th.equal(minibatch_targets, targets[indices])
        for got, expected in zip(one_per_block[step], all_in_one[step], strict=True):
            assert th.equal(got, expected)


# ---- the frozen-target pass FQI and FQE share, and train() as SB3 calls it ----------------------------------------


@pytest.mark.parametrize("chunk_size", [1, 4, len(ROWS), 100])
def test_frozen_targets_pass_in_chunks(chunk_size):
    """r + gamma (1 - terminated) V(s'), V given chunk by chunk in order, without gradient, whatever the chunk size."""
    data = make_model(DISCRETE).transitions()
    calls: list[tuple[slice, bool]] = []

    def next_value(next_obs: th.Tensor, rows: slice) -> th.Tensor:
        calls.append((rows, th.is_grad_enabled()))
        assert th.equal(next_obs, th.as_tensor(data.next_observations[rows]))
        return next_obs.sum(dim=1)

    targets = frozen_targets(data, next_value, GAMMA, chunk_size, th.as_tensor, th.device("cpu"))
    expected = rewards() + GAMMA * (1.0 - TERMINATED) * next_obs().sum(axis=1)
    np.testing.assert_allclose(targets.numpy(), expected, rtol=1e-6)
    starts = list(range(0, len(ROWS), chunk_size))
    assert [(rows.start, rows.stop) for rows, _ in calls] == [(start, start + chunk_size) for start in starts]
    assert not any(grad for _, grad in calls)


def test_fqi_and_fqe_targets_are_the_shared_pass(monkeypatch):
    """FQI.compute_targets and FQE.compute_targets are the one pass of sb3_course.common.targets."""
    import sb3_course.offline.fqe as fqe_module

    model = make_model(DISCRETE)
    passes: list[str] = []
    for module, name in ((fqi_module, "FQI"), (fqe_module, "FQE")):
        original = module.frozen_targets
        assert original is frozen_targets

        def counted(*args: Any, _name: str = name, _original: Any = original, **kwargs: Any) -> th.Tensor:
            passes.append(_name)
            return _original(*args, **kwargs)

        monkeypatch.setattr(module, "frozen_targets", counted)
    model.compute_targets(model.transitions())
    fqe = FQE(model, model.replay_buffer, gamma=GAMMA, n_iterations=2, gradient_steps=1, seed=0, device="cpu")
    fqe.fit()
    assert passes == ["FQI", "FQE", "FQE"]  # FQI's pass, then one per FQE iteration


def test_train_has_sb3_signature():
    """train(gradient_steps, batch_size) -> None, as OffPolicyAlgorithm.learn calls it: no callback, no counting."""
    assert inspect.signature(FQI.train) == inspect.signature(OffPolicyAlgorithm.train)
    model = hand_made_fqi(DISCRETE, 1, gamma=GAMMA, n_iterations=3)
    model.offline = False  # online: K iterations per call
    model.set_logger(Logger(folder=None, output_formats=[]))
    num_timesteps = model.num_timesteps
    assert model.train(gradient_steps=2, batch_size=4) is None  # type: ignore[func-returns-value]
    assert (model._n_iterations, model._n_updates, model.num_timesteps) == (3, 6, num_timesteps)
