"""
The cross-entropy method of FQI's continuous actions (``sb3_course.common.cem.cem_maximize``), on concave
``Q(s, a) = -||a - c(s)||^2`` whose maximiser over ``[-1, 1]^d`` is known: ``clip(c(s), -1, 1)``.
"""

import inspect

import numpy as np
import pytest
import torch as th

from sb3_course import FQI
from sb3_course.common.cem import cem_maximize
from sb3_course.fqi.policies import CEMQPolicy

CPU = th.device("cpu")
N_STATES = 256
# the CEM parameters CEMQPolicy uses by default (cem_iterations, cem_population, cem_elite_frac, cem_initial_std)
POLICY_DEFAULTS = dict(iterations=3, population=64, elite_frac=0.1, initial_std=1.0)


class Quadratic:
    """``Q(s, a) = -||a - c(s)||^2`` for a batch of states, counting its calls and checking the actions it gets."""

    def __init__(self, centres: th.Tensor):
        self.centres = centres
        self.calls = 0
        self.max_abs_action = 0.0

    def __call__(self, state_index: th.Tensor, actions: th.Tensor) -> th.Tensor:
        self.calls += 1
        assert state_index.shape == (actions.shape[0],)
        self.max_abs_action = max(self.max_abs_action, actions.abs().max().item())
        return -((actions - self.centres[state_index]) ** 2).sum(dim=1)

    def best(self) -> tuple[th.Tensor, th.Tensor]:
        """The true maximiser over the box and the true maximum."""
        argmax = self.centres.clamp(-1.0, 1.0)
        return argmax, self(th.arange(len(argmax)), argmax)


def interior_centres(dim: int, seed: int) -> th.Tensor:
    generator = th.Generator().manual_seed(seed)
    return th.rand(N_STATES, dim, generator=generator) * 1.8 - 0.9


def outside_centres(dim: int, seed: int) -> th.Tensor:
    """Every coordinate outside the box, at 1.5 to 2.5 on either side: the maximiser is a corner."""
    generator = th.Generator().manual_seed(seed)
    sign = th.where(th.rand(N_STATES, dim, generator=generator) < 0.5, -1.0, 1.0)
    return sign * (1.5 + th.rand(N_STATES, dim, generator=generator))


def search(q: Quadratic, dim: int, seed: int, **kwargs) -> tuple[th.Tensor, th.Tensor]:
    generator = th.Generator().manual_seed(1000 + seed)
    return cem_maximize(q, N_STATES, dim, CPU, generator=generator, **kwargs)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("dim", [1, 3])
def test_finds_interior_maximiser(dim, seed):
    """
    Stated tolerance, population 64, 5 iterations, 256 states with different c(s) in [-0.9, 0.9]^d:
    the median coordinate error is below 0.01, 90% of the states are within 0.1 on every coordinate
    (d = 1: 99% within 0.05), and 95% of the states lose less than 0.05 of Q.
    """
    q = Quadratic(interior_centres(dim, seed))
    actions, values = search(q, dim, seed, iterations=5, population=64)
    assert actions.shape == (N_STATES, dim) and values.shape == (N_STATES,)
    argmax, maximum = q.best()
    error = (actions - argmax).abs().max(dim=1).values
    assert error.median() < 0.01
    assert (error < 0.1).float().mean() >= 0.9
    if dim == 1:
        assert (error < 0.05).float().mean() >= 0.99
    gap = maximum - values
    assert (gap >= -1e-6).all(), "CEM reported a value above the true maximum"
    assert (gap < 0.05).float().mean() >= 0.95
    # the batch is searched at once: one call of Q per iteration
    assert q.calls == 5 + 1  # (+ the call of q.best())


def test_more_search_is_better():
    """The tolerance above is CEM's, not luck: a larger population gets closer (d = 3)."""
    errors = []
    for population in (16, 256):
        q = Quadratic(interior_centres(3, 0))
        actions, _ = search(q, 3, 0, iterations=5, population=population)
        errors.append((actions - q.best()[0]).abs().mean().item())
    assert errors[1] < errors[0] / 2
    assert errors[1] < 0.01


@pytest.mark.parametrize("dim", [1, 3])
def test_returns_the_value_of_the_returned_action(dim):
    """The second output is max_a Q(s, a) as found: Q at the returned action, the best of every sampled action."""
    q = Quadratic(interior_centres(dim, 2))
    actions, values = search(q, dim, 2, iterations=4, population=32)
    th.testing.assert_close(values, q(th.arange(N_STATES), actions))


@pytest.mark.parametrize("dim", [1, 3])
def test_respects_bounds(dim):
    """Maximisers far outside the box: every action evaluated and returned stays in [-1, 1]^d."""
    q = Quadratic(outside_centres(dim, 0) * 10)
    actions, values = search(q, dim, 0, iterations=5, population=64, initial_std=5.0)
    assert q.max_abs_action <= 1.0
    assert actions.abs().max() <= 1.0
    assert th.isfinite(values).all()


@pytest.mark.parametrize("dim", [1, 3])
def test_finds_clipped_maximiser_when_the_search_covers_the_box(dim):
    """
    Stated tolerance: with a first distribution as wide as the box (std 1), population 64, 5 iterations, the
    clipped maximiser (a corner) is found within 0.05 on every coordinate for 85% of the states and within 0.2 for 95%
    (d = 1: all of them, exactly, since clipped samples land on the bound).
    """
    q = Quadratic(outside_centres(dim, 0))
    actions, _ = search(q, dim, 0, iterations=5, population=64, initial_std=1.0)
    argmax, _ = q.best()
    error = (actions - argmax).abs().max(dim=1).values
    assert (error < 0.05).float().mean() >= 0.85
    assert (error < 0.2).float().mean() >= 0.95
    if dim == 1:
        assert (error == 0).all()


def test_policy_defaults_reach_the_bound_in_1d():
    """
    With CEMQPolicy's defaults, a 1-D action whose best value is the bound (Pendulum's full torque, say) must be found
    within 0.05 for 99% of the states. The first distribution N(0, 0.5) puts 2% of its samples beyond the bound, and
    the elite std shrinks about 3x per iteration, so the mean often stalls before the bound (about 6% of the states
    miss it by more than 0.05, up to 0.3): the targets' max_a' Q(s', a') is then underestimated there.
    """
    defaults = inspect.signature(CEMQPolicy).parameters
    assert {name: defaults[f"cem_{name}"].default for name in POLICY_DEFAULTS} == POLICY_DEFAULTS, "update POLICY_DEFAULTS"
    q = Quadratic(outside_centres(1, 0))
    actions, _ = search(q, 1, 0, **POLICY_DEFAULTS)
    error = (actions - q.best()[0]).abs().max(dim=1).values
    assert (error < 0.05).float().mean() >= 0.99, f"{(error >= 0.05).float().mean():.1%} of the states miss the bound"


def test_single_elite_and_generator():
    """elite_frac so small that one elite is kept still works; the same generator seed gives the same search."""
    centres = interior_centres(2, 3)
    results = []
    for _ in range(2):
        results.append(search(Quadratic(centres), 2, 3, iterations=3, population=8, elite_frac=0.01))
    th.testing.assert_close(results[0][0], results[1][0])
    th.testing.assert_close(results[0][1], results[1][1])
    assert th.isfinite(results[0][1]).all()
    other = cem_maximize(Quadratic(centres), N_STATES, 2, CPU, 3, 8, 0.01, generator=th.Generator().manual_seed(7))
    assert not th.equal(other[0], results[0][0])


# ---- FQI's Box actions: predict(deterministic=True) is deterministic ------------------------------------------------


def test_deterministic_predict_is_deterministic_and_draws_nothing_global():
    """
    The deterministic search has a generator of its own, seeded afresh at each call: the same observations give the
    same actions, and the global torch generator (of exploration and the targets) is left where it was.
    """
    model = FQI("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[16], cem_population=16), device="cpu", seed=0)
    model.exploration_rate = 0.0
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    state = th.get_rng_state()
    first, _ = model.predict(obs, deterministic=True)
    assert th.equal(th.get_rng_state(), state), "a deterministic predict drew from the global generator"
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)
    # the exploring path and the targets still search with the global generator (seeded runs are unchanged)
    model.predict(obs, deterministic=False)
    assert not th.equal(th.get_rng_state(), state)
    state = th.get_rng_state()
    model.policy.max_q(model.policy.obs_to_tensor(obs)[0], double_q=False)
    assert not th.equal(th.get_rng_state(), state)
