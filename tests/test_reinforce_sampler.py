"""
REINFORCE's fast paths of the rollouts: ``REINFORCEPolicy.rollout_sampler()`` samples the same actions as the policy's
``forward`` (and is the policy itself when a hook could run), ``EpisodeBuffer``'s ``_column`` builds the same arrays as
the ``np.stack`` it replaced, and a seeded run learns the same parameters, bit for bit, through either path.
"""

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.envs import SpaceEnv
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from torch.nn.modules import module as module_hooks

from sb3_course import REINFORCE
from sb3_course.common.episodes import _column
from sb3_course.common.obs import join, take
from sb3_course.reinforce.policies import REINFORCEPolicy

IMAGE = spaces.Box(0, 255, (36, 36, 1), dtype=np.uint8)  # channel-last: SB3 transposes it for the CNN
VECTOR = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

# (policy, observation space, action space, policy_kwargs)
CASES = [
    pytest.param("MlpPolicy", VECTOR, spaces.Discrete(3), {}, id="Discrete-Tanh"),
    pytest.param("MlpPolicy", VECTOR, spaces.Discrete(3), dict(activation_fn=nn.ReLU), id="Discrete-ReLU"),
    pytest.param("MlpPolicy", VECTOR, spaces.Box(-2.0, 2.0, (1,), dtype=np.float32), {}, id="Box-Pendulum"),
    pytest.param(
        "MlpPolicy",
        spaces.Box(-1.0, 1.0, (2, 3), dtype=np.float32),
        spaces.Box(-1.0, 1.0, (2, 2), dtype=np.float32),
        dict(activation_fn=nn.ReLU),
        id="Box2d-Box2d-ReLU",
    ),
    pytest.param("MlpPolicy", spaces.Discrete(5), spaces.MultiDiscrete([2, 3]), {}, id="DiscreteObs-MultiDiscrete"),
    pytest.param(
        "MlpPolicy",
        spaces.MultiBinary(4),
        spaces.MultiBinary(3),
        dict(activation_fn=nn.ReLU, net_arch=dict(pi=[16], vf=[8])),
        id="MultiBinary-ReLU",
    ),
    pytest.param(
        "MlpPolicy",
        spaces.MultiDiscrete([3, 2]),
        spaces.Box(-1.0, 1.0, (2,), dtype=np.float32),
        dict(net_arch=[]),
        id="MultiDiscreteObs-no-hidden-layer",
    ),
    pytest.param(
        "MultiInputPolicy",
        spaces.Dict({"a": spaces.Box(-1.0, 1.0, (2,), dtype=np.float32), "b": spaces.Discrete(3)}),
        spaces.Discrete(2),
        {},
        id="Dict",
    ),
    pytest.param(
        "MultiInputPolicy",
        spaces.Dict({"image": IMAGE, "vector": VECTOR}),
        spaces.MultiDiscrete([2, 2]),
        dict(activation_fn=nn.ReLU),
        id="Dict-image",
    ),
    pytest.param("CnnPolicy", IMAGE, spaces.Discrete(4), {}, id="Cnn-DQN2013"),
    pytest.param(
        "CnnPolicy",
        IMAGE,
        spaces.Box(-1.0, 1.0, (2,), dtype=np.float32),
        dict(features_extractor_class=NatureCNN, activation_fn=nn.Tanh),
        id="Cnn-Nature-Box",
    ),
]
N_ENVS = 3


def make_model(policy: str, observation_space: spaces.Space, action_space: spaces.Space, **policy_kwargs: Any) -> REINFORCE:
    env = DummyVecEnv([lambda: SpaceEnv(observation_space, action_space)] * N_ENVS)
    return REINFORCE(policy, env, n_episodes=2, policy_kwargs=policy_kwargs, seed=0, device="cpu")


def observation_batch(policy: REINFORCEPolicy, n: int = 64) -> Any:
    """``n`` observations of the policy's (transposed) space, as the tensors the rollouts give the sampler."""
    policy.observation_space.seed(0)
    samples = [policy.observation_space.sample() for _ in range(n)]
    return obs_as_tensor(join(samples, np.stack), policy.device)  # type: ignore[arg-type]


@pytest.mark.parametrize("policy_name, observation_space, action_space, policy_kwargs", CASES)
def test_sampler_draws_the_actions_of_forward(
    policy_name: str, observation_space: spaces.Space, action_space: spaces.Space, policy_kwargs: dict[str, Any]
) -> None:
    """From the same torch seed, several draws in a row of the sampler and of ``policy(obs)`` are equal tensors."""
    policy = make_model(policy_name, observation_space, action_space, **policy_kwargs).policy
    policy.set_training_mode(False)
    with th.no_grad():
        # the action layer's initial gain 0.01 leaves the logits close to 0, the sampled actions almost blind to the
        # layers before: a larger one makes any difference in them show in the actions
        policy.action_net.get_parameter("weight").mul_(100.0)
    obs = observation_batch(policy)
    sample = policy.rollout_sampler()
    assert sample is not policy and not isinstance(sample, nn.Module)
    with th.no_grad():
        th.manual_seed(1)
        expected = [policy(obs) for _ in range(5)]
        th.manual_seed(1)
        actual = [sample(obs) for _ in range(5)]
    for draw, (a, b) in enumerate(zip(actual, expected, strict=True)):
        assert a.dtype == b.dtype and a.shape == b.shape == (64, *(action_space.shape or ())), draw
        assert th.equal(a, b), draw
    # the draws are random (were they all equal, the streams' alignment would not be checked)
    assert not all(th.equal(expected[0], b) for b in expected[1:])


class Calls:
    """A forward (pre-)hook counting its calls on ``module`` with gradients off (the rollouts) and on (the update)."""

    def __init__(self, module: nn.Module):
        self.module = module
        self.no_grad = 0
        self.grad = 0

    def __call__(self, module: nn.Module, *args: Any) -> None:
        if module is self.module:
            if th.is_grad_enabled():
                self.grad += 1
            else:
                self.no_grad += 1


HOOKED_LAYERS: dict[str, Callable[[REINFORCEPolicy], nn.Module]] = {
    "actor-Linear": lambda policy: policy.actor[0],
    "action_net": lambda policy: policy.action_net,
    "features_extractor": lambda policy: policy.features_extractor,
}


@pytest.mark.parametrize("kind", ["forward", "forward_pre"])
@pytest.mark.parametrize("layer", list(HOOKED_LAYERS))
def test_module_hook_falls_back_to_the_policy(kind: str, layer: str) -> None:
    """With a hook on a layer the sampler is the policy and the hook runs at every rollout step; without it, a function."""
    model = make_model("MlpPolicy", VECTOR, spaces.Discrete(2), net_arch=[8])
    policy = model.policy
    calls = Calls(HOOKED_LAYERS[layer](policy))
    register = calls.module.register_forward_hook if kind == "forward" else calls.module.register_forward_pre_hook
    handle = register(calls)
    assert policy.rollout_sampler() is policy
    model.learn(40)
    assert model.num_timesteps >= 40
    assert calls.no_grad == model.num_timesteps // N_ENVS  # once per step of the rollouts
    assert calls.grad > 0  # and in the updates
    handle.remove()
    assert policy.rollout_sampler() is not policy


@pytest.mark.parametrize("kind", ["forward", "forward_pre"])
def test_global_hook_falls_back_to_the_policy(kind: str) -> None:
    """With a global forward (pre-)hook the sampler is the policy and the hook runs at every rollout step."""
    model = make_model("MlpPolicy", VECTOR, spaces.Discrete(2), net_arch=[8])
    policy = model.policy
    calls = Calls(policy.actor[0])
    register = (
        module_hooks.register_module_forward_hook if kind == "forward" else module_hooks.register_module_forward_pre_hook
    )
    handle = register(calls)
    try:
        assert policy.rollout_sampler() is policy
        model.learn(40)
    finally:
        handle.remove()
    assert calls.no_grad == model.num_timesteps // N_ENVS > 0
    assert policy.rollout_sampler() is not policy


def test_compiled_module_falls_back_to_the_policy() -> None:
    """A compiled module (``Module.compile``, nothing compiled until it is called) makes the sampler the policy."""
    policy = make_model("MlpPolicy", VECTOR, spaces.Discrete(2), net_arch=[8]).policy
    assert policy.rollout_sampler() is not policy
    policy.action_net.compile()
    assert policy.rollout_sampler() is policy


# ---- _column against the np.stack it replaced ------------------------------------------------------------------------

DTYPES = [np.float32, np.float16, np.uint8, np.bool_, np.int64]


@st.composite
def vec_env_steps(draw: st.DrawFn, n_envs: int, n_steps: int) -> list[np.ndarray]:
    """``n_steps`` arrays of shape ``(n_envs, *shape)``: a scalar per env, vectors or small images."""
    dtype = draw(st.sampled_from(DTYPES))
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=1, max_side=5))
    # every element drawn (no fill): the envs' entries differ, so the wrong env's column shows
    return [draw(hnp.arrays(dtype, (n_envs, *shape), fill=st.nothing())) for _ in range(n_steps)]


@st.composite
def columns(draw: st.DrawFn, as_dict: bool) -> tuple[list[Any], int]:
    """The steps of a ``VecEnv`` (arrays, or dicts of two arrays) and the env whose column is taken."""
    n_envs = draw(st.integers(1, 4))
    n_steps = draw(st.integers(1, 12))
    if as_dict:
        a, b = draw(vec_env_steps(n_envs, n_steps)), draw(vec_env_steps(n_envs, n_steps))
        steps: list[Any] = [{"a": x, "b": y} for x, y in zip(a, b, strict=True)]
    else:
        steps = draw(vec_env_steps(n_envs, n_steps))
    return steps, draw(st.integers(0, n_envs - 1))


def assert_same_array(actual: np.ndarray, expected: np.ndarray) -> None:
    assert actual.dtype == expected.dtype and actual.shape == expected.shape
    assert actual.flags.c_contiguous
    assert np.array_equal(actual, expected, equal_nan=actual.dtype.kind == "f")
    assert actual.tobytes() == expected.tobytes()  # NaN payloads and signed zeros included


@given(columns(as_dict=False))
def test_column_of_arrays_is_np_stack(case: tuple[list[np.ndarray], int]) -> None:
    """``_column`` of array steps: the array, dtype, shape and bytes of ``np.stack`` of the env's entries, C-contiguous."""
    steps, env_idx = case
    assert_same_array(_column(steps, env_idx), np.stack([step[env_idx] for step in steps]))


@given(columns(as_dict=True))
def test_column_of_dicts_is_np_stack(case: tuple[list[dict[str, np.ndarray]], int]) -> None:
    """``_column`` of dict steps: per key, what ``join([take(obs, env_idx) ...], np.stack)`` gave."""
    steps, env_idx = case
    actual, expected = _column(steps, env_idx), join([take(obs, env_idx) for obs in steps], np.stack)
    assert isinstance(actual, dict) and isinstance(expected, dict)
    assert list(actual) == list(expected) == ["a", "b"]
    for key in expected:
        assert_same_array(actual[key], expected[key])


# ---- the whole run, bit for bit --------------------------------------------------------------------------------------


def learned(env_id: str) -> tuple[dict[str, th.Tensor], REINFORCE]:
    """:return: the initial parameters of a seeded REINFORCE (2 envs) and the model after 600 steps"""
    env = make_vec_env(env_id, n_envs=2, seed=0)
    model = REINFORCE("MlpPolicy", env, n_episodes=2, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")
    initial = {name: value.clone() for name, value in model.policy.state_dict().items()}
    return initial, model.learn(600)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_sampler_and_forward_learn_the_same_parameters(env_id: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A seeded run learns the same parameters (th.equal) whether its rollouts use the sampler or ``forward``."""
    initial, with_sampler = learned(env_id)
    assert with_sampler.policy.rollout_sampler() is not with_sampler.policy  # the fast path was the one taken
    monkeypatch.setattr(REINFORCEPolicy, "rollout_sampler", lambda self: self)
    _, with_forward = learned(env_id)
    assert with_forward.policy.rollout_sampler() is with_forward.policy
    assert with_sampler.num_timesteps == with_forward.num_timesteps
    assert with_sampler._n_updates == with_forward._n_updates > 0
    expected = with_forward.policy.state_dict()
    moved = False
    for name, value in with_sampler.policy.state_dict().items():
        assert th.equal(value, expected[name]), name
        moved = moved or not th.equal(value, initial[name])
    assert list(expected) == list(initial)
    assert moved  # the updates changed the parameters: equal parameters say something
