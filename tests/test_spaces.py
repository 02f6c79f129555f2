"""
The observation and action spaces our five algorithms support, and the clear error for those they do not, adapted
from SB3's tests/test_spaces.py.
"""

import re
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.algos import LOSS_KEYS, TABULAR, make_model
from helpers.asserts import assert_finite_parameters
from helpers.envs import ShiftedSpacesEnv, SpaceEnv
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecTransposeImage

from sb3_course import FQI, REINFORCE
from sb3_course.common.spaces import check_spaces
from sb3_course.reinforce.reinforce import SUPPORTED_ACTION_SPACES, SUPPORTED_OBSERVATION_SPACES
from sb3_course.tabular.policies import TabularPolicy

BOX_OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
DISCRETE_OBS = spaces.Discrete(5)
# FQI: rounds of 40 transitions, two iterations of 5 steps after each
FQI_BUDGET: dict[str, Any] = dict(train_freq=40, gradient_steps=5, batch_size=8)


def case_id(value: Any) -> str:
    if isinstance(value, type):
        return value.__name__
    if isinstance(value, dict):
        return "-".join(f"{key}={item}" for key, item in value.items()) or "default"
    return str(value)


def learn(algo: type[BaseAlgorithm], env: gym.Env, total_timesteps: int, **kwargs: Any) -> Any:
    """
    ``algo`` learns ``total_timesteps`` on ``env`` (FQI in rounds of 40 transitions): the budget was run, the updates
    happened, every logged loss and every parameter is finite.
    """
    model = make_model(algo, env, **{**(FQI_BUDGET if algo is FQI else {}), **kwargs})
    model.learn(total_timesteps)
    assert model.num_timesteps >= total_timesteps
    if algo is REINFORCE:
        # episodes of 10 steps, 2 per update
        assert model._n_updates >= total_timesteps // (2 * 10)
    if algo is FQI:
        assert model._n_iterations == 2 * (total_timesteps // 40)
    if algo not in TABULAR:
        for name in LOSS_KEYS[algo]:
            assert np.isfinite(model.logger.name_to_value[name]), name
    assert_finite_parameters(model)
    return model


# ---- supported action spaces ----------------------------------------------------------------------------------------

ACTION_SPACES = [
    spaces.Discrete(3),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
    spaces.Box(0.0, 5.0, shape=(3,), dtype=np.float32),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(3),
]
# SB3's PPO and A2C accept Box actions of any shape; REINFORCE and FQI do not reject them, so they must train
MULTIDIM_BOX = spaces.Box(-1.0, 1.0, shape=(2, 2), dtype=np.float32)
# (algorithm, its options, action space, timesteps)
ACTION_CASES: list[tuple[type[BaseAlgorithm], dict[str, Any], spaces.Space, int]] = [
    *[(REINFORCE, dict(baseline=baseline), space, 200) for space in ACTION_SPACES for baseline in ("none", "value")],
    (REINFORCE, {}, MULTIDIM_BOX, 40),
    *[(FQI, {}, space, 80) for space in [*ACTION_SPACES[:4], MULTIDIM_BOX]],
    *[(algo, {}, spaces.Discrete(3), 200) for algo in TABULAR],
]


@pytest.mark.parametrize("algo, options, action_space, total_timesteps", ACTION_CASES, ids=case_id)
def test_action_spaces(algo, options, action_space, total_timesteps):
    observation_space = DISCRETE_OBS if algo in TABULAR else BOX_OBS
    env = SpaceEnv(observation_space, action_space)
    model = learn(algo, env, total_timesteps, **options)
    assert env.n_steps == model.num_timesteps
    # the actions are the policy's samples, shaped as the action space
    obs = np.stack([observation_space.sample() for _ in range(4)])
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.shape == (4, *action_space.shape)
    assert all(action_space.contains(action) for action in actions)
    action, _ = model.predict(observation_space.sample())
    assert action.shape == action_space.shape


@pytest.mark.parametrize("algo", [REINFORCE, FQI])
def test_float64_action_space(algo):
    """SB3's test_float64_action_space: the predicted action keeps the float64 dtype."""
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
    env = gym.wrappers.TimeLimit(SpaceEnv(BOX_OBS, action_space, ep_length=1000), max_episode_steps=10)
    model = learn(algo, env, total_timesteps=64 if algo is REINFORCE else 80)
    initial_obs, _ = env.reset()
    action, _ = model.predict(initial_obs, deterministic=False)
    assert action.dtype == env.action_space.dtype


# ---- supported observation spaces -----------------------------------------------------------------------------------

OBSERVATION_SPACES = [
    spaces.Discrete(5),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(4),
    spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
    spaces.Box(-1.0, 1.0, shape=(2, 3), dtype=np.float64),
]
SMALL_DICT = spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(3)})
LARGE_DICT = spaces.Dict(
    {
        "vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
        "disc": spaces.Discrete(3),
        "multi": spaces.MultiBinary(2),
        "md": spaces.MultiDiscrete([2, 2]),
    }
)
BOX_ACTIONS = spaces.Box(-1, 1, shape=(2,), dtype=np.float32)
# (algorithm, its options, observation space, action space, timesteps)
OBSERVATION_CASES: list[tuple[type[BaseAlgorithm], dict[str, Any], spaces.Space, spaces.Space, int]] = [
    *[
        (REINFORCE, dict(baseline=baseline), space, spaces.Discrete(2), 100)
        for space in OBSERVATION_SPACES
        for baseline in ("mean", "value")
    ],
    *[(REINFORCE, dict(baseline=baseline), LARGE_DICT, BOX_ACTIONS, 100) for baseline in ("none", "value")],
    *[
        (FQI, {}, space, action_space, 80)
        for space in [*OBSERVATION_SPACES[:3], OBSERVATION_SPACES[4], SMALL_DICT]
        for action_space in (spaces.Discrete(2), spaces.Box(-1.0, 1.0, shape=(2,)))
    ],
    *[(algo, {}, spaces.Discrete(5), spaces.Discrete(2), 100) for algo in TABULAR],
]


@pytest.mark.parametrize("algo, options, obs_space, action_space, total_timesteps", OBSERVATION_CASES, ids=case_id)
def test_observation_spaces(algo, options, obs_space, action_space, total_timesteps):
    env = SpaceEnv(obs_space, action_space)
    model = learn(algo, env, total_timesteps, **options)
    assert env.n_steps == model.num_timesteps
    obs = obs_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == action_space.shape
    assert action_space.contains(action)
    if algo is not REINFORCE and isinstance(action_space, spaces.Discrete):
        assert model.q_values(obs).shape == (1, 2)


# ---- unsupported spaces: a clear error ------------------------------------------------------------------------------

SUPPORTED_ACTIONS: dict[type[BaseAlgorithm], set[str]] = {
    REINFORCE: {"Discrete", "Box", "MultiDiscrete", "MultiBinary"},
    FQI: {"Discrete", "Box"},
    **{algo: {"Discrete"} for algo in TABULAR},
}
SUPPORTED_OBSERVATIONS: dict[type[BaseAlgorithm], set[str]] = {
    REINFORCE: {"Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"},
    FQI: {"Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"},
    **{algo: {"Discrete"} for algo in TABULAR},
}


def frozen_lake_observed_as(observation, space: spaces.Space) -> gym.Env:
    return gym.wrappers.TransformObservation(gym.make("FrozenLake-v1"), observation, space)


UNSUPPORTED_ACTION_SPACES = [
    spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)]),
    spaces.Dict({"a": spaces.Discrete(2)}),
]
# (algorithm, the env); every env here has a supported observation space
UNSUPPORTED_ACTION_CASES = [
    *[
        pytest.param(REINFORCE, lambda space=space: SpaceEnv(BOX_OBS, space), id=f"REINFORCE-{space}")
        for space in [*UNSUPPORTED_ACTION_SPACES, spaces.Text(5)]
    ],
    *[
        pytest.param(FQI, lambda space=space: SpaceEnv(BOX_OBS, space), id=f"FQI-{space}")
        for space in [spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(3), *UNSUPPORTED_ACTION_SPACES]
    ],
    *[pytest.param(algo, lambda: gym.make("Pendulum-v1"), id=f"{algo.__name__}-Pendulum-v1") for algo in TABULAR],
    *[
        pytest.param(algo, lambda: SpaceEnv(DISCRETE_OBS, spaces.MultiDiscrete([2, 3])), id=f"{algo.__name__}-MultiDiscrete")
        for algo in TABULAR
    ],
]
UNSUPPORTED_OBSERVATION_CASES = [
    *[
        pytest.param(
            algo,
            lambda: SpaceEnv(spaces.Tuple([BOX_OBS, spaces.Discrete(2)]), spaces.Discrete(2)),
            id=f"{algo.__name__}-Tuple",
        )
        for algo in (REINFORCE, FQI)
    ],
    *[pytest.param(algo, lambda: gym.make("CartPole-v1"), id=f"{algo.__name__}-CartPole-v1") for algo in TABULAR],
    *[
        pytest.param(
            algo,
            lambda: frozen_lake_observed_as(lambda s: np.array([s // 4, s % 4]), spaces.MultiDiscrete([4, 4])),
            id=f"{algo.__name__}-MultiDiscrete",
        )
        for algo in TABULAR
    ],
    *[
        pytest.param(
            algo,
            lambda: frozen_lake_observed_as(lambda s: {"s": s}, spaces.Dict({"s": spaces.Discrete(16)})),
            id=f"{algo.__name__}-Dict",
        )
        for algo in TABULAR
    ],
]


def assert_names_supported(message: str, prefix: str, supported: set[str]) -> None:
    """``message`` is ``prefix`` then the comma-separated names of the supported spaces (and the Dict note)."""
    assert message.startswith(prefix), message
    names = message[len(prefix) :].removesuffix(" (a Dict of the others, not nested)")
    assert set(names.split(", ")) == supported, message


UNSUPPORTED_CASES = [
    *[pytest.param("action", *case.values, id=f"action-{case.id}") for case in UNSUPPORTED_ACTION_CASES],
    *[pytest.param("observation", *case.values, id=f"observation-{case.id}") for case in UNSUPPORTED_OBSERVATION_CASES],
]


@pytest.mark.parametrize("kind, algo, make_env", UNSUPPORTED_CASES)
def test_unsupported_space(kind, algo, make_env):
    env = make_env()
    with pytest.raises(ValueError, match=f"{kind} space") as excinfo:
        make_model(algo, env)
    # catchable the SB3 way too (SB3 asserts its supported_action_spaces)
    assert isinstance(excinfo.value, AssertionError)
    space = env.action_space if kind == "action" else env.observation_space
    prefix = f"{algo.__name__} does not support the {kind} space {space}; supported {kind} spaces: "
    supported = SUPPORTED_ACTIONS if kind == "action" else SUPPORTED_OBSERVATIONS
    assert_names_supported(str(excinfo.value), prefix, supported[algo])
    if kind == "observation" and algo in TABULAR:
        assert re.search(r"supported observation spaces: Discrete$", str(excinfo.value))


def test_reinforce_multidimensional_multibinary_action_space():
    action_space = spaces.MultiBinary([2, 3])
    with pytest.raises(ValueError, match="multi-dimensional") as excinfo:
        REINFORCE("MlpPolicy", SpaceEnv(BOX_OBS, action_space), device="cpu")
    assert "MultiBinary" in str(excinfo.value)


def assert_lists_supported(message: str, names: tuple[str, ...]) -> None:
    for name in names:
        assert name in message, f"{name!r} missing from {message!r}"


def test_reinforce_unsupported_nested_dict_observation_space():
    obs_space = spaces.Dict({"outer": spaces.Dict({"inner": BOX_OBS})})
    # SB3's DummyVecEnv refuses nested spaces before the algorithm sees them
    with pytest.raises((ValueError, NotImplementedError), match=r"(?i)nested"):
        REINFORCE("MultiInputPolicy", SpaceEnv(obs_space, spaces.Discrete(2)), device="cpu")
    # the algorithm's own check, for VecEnvs that do not refuse them
    model = SimpleNamespace(observation_space=obs_space, action_space=spaces.Discrete(2))
    with pytest.raises(ValueError, match="observation space") as excinfo:
        check_spaces(model, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)  # type: ignore[arg-type]
    message = str(excinfo.value)
    assert "inner" in message and "nested" in message
    assert_lists_supported(message, ("Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"))

    tuple_inside = SimpleNamespace(
        observation_space=spaces.Dict({"t": spaces.Tuple([BOX_OBS])}), action_space=spaces.Discrete(2)
    )
    with pytest.raises(ValueError, match="observation space"):
        check_spaces(tuple_inside, SUPPORTED_OBSERVATION_SPACES, SUPPORTED_ACTION_SPACES)  # type: ignore[arg-type]


def test_reinforce_supported_spaces_pass_check():
    for action_space in ACTION_SPACES:
        for obs_space in [*OBSERVATION_SPACES, spaces.Dict({"a": BOX_OBS, "b": spaces.Discrete(2)})]:
            check_spaces(
                SimpleNamespace(observation_space=obs_space, action_space=action_space),  # type: ignore[arg-type]
                SUPPORTED_OBSERVATION_SPACES,
                SUPPORTED_ACTION_SPACES,
            )


def test_tabular_policy_rejects_other_spaces():
    with pytest.raises(ValueError, match="TabularPolicy does not support the observation space Box"):
        TabularPolicy(spaces.Box(0, 1, (2,)), spaces.Discrete(2))


# ---- images ---------------------------------------------------------------------------------------------------------

IMAGE_SPACE = spaces.Box(0, 255, shape=(36, 36, 1), dtype=np.uint8)
# (algorithm, action space, episode length, hyperparameters, timesteps, gradient steps expected)
IMAGE_CASES: list[tuple[type[BaseAlgorithm], spaces.Space, int, dict[str, Any], int, int]] = [
    (
        REINFORCE,
        spaces.Discrete(2),
        3,
        dict(n_episodes=2, baseline="none", policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=16))),
        6,
        1,
    ),
    *[
        (
            FQI,
            action_space,
            5,
            dict(
                train_freq=16,
                gradient_steps=2,
                batch_size=4,
                n_iterations=1,
                policy_kwargs=dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8), **cem),
            ),
            16,
            2,
        )
        for action_space, cem in [
            (spaces.Discrete(2), {}),
            (spaces.Box(-1.0, 1.0, shape=(1,)), dict(cem_population=8, cem_iterations=2)),
        ]
    ],
]


@pytest.mark.parametrize(
    "algo, action_space, ep_length, kwargs, total_timesteps, n_updates",
    IMAGE_CASES,
    ids=[f"{case[0].__name__}-{case[1]}" for case in IMAGE_CASES],
)
def test_image_observation(algo, action_space, ep_length, kwargs, total_timesteps, n_updates):
    """Image observations (uint8, channel-last) go through the CnnPolicy's DQN2013CNN (transposed by SB3), which trains."""
    env = make_vec_env(lambda: SpaceEnv(IMAGE_SPACE, action_space, ep_length=ep_length), n_envs=2)
    extra = {} if algo is REINFORCE else dict(buffer_size=1000)
    model = algo("CnnPolicy", env, device="cpu", seed=0, **extra, **kwargs)
    assert isinstance(model.get_env(), VecTransposeImage)
    cnn = model.policy.features_extractor if algo is REINFORCE else model.policy.q_net.features_extractor
    before = {name: tensor.clone() for name, tensor in cnn.state_dict().items()}
    model.learn(total_timesteps)
    assert model._n_updates == n_updates
    assert any(not th.equal(before[name], tensor) for name, tensor in cnn.state_dict().items()), "the CNN never trained"
    if algo is REINFORCE:
        assert model.rollout_buffer.n_pending_steps == 0


# ---- truncation, for every observation type -------------------------------------------------------------------------


@pytest.mark.parametrize("algo", [REINFORCE, FQI])
@pytest.mark.parametrize(
    "obs_space",
    [spaces.Discrete(4), spaces.MultiBinary(3), spaces.MultiDiscrete([2, 3]), SMALL_DICT],
    ids=str,
)
def test_truncated_episodes_bootstrap(algo, obs_space):
    """Time-limit cuts: the value of the final observation (of every observation type) bootstraps the returns."""
    env = gym.wrappers.TimeLimit(SpaceEnv(obs_space, spaces.Discrete(2), ep_length=1000), max_episode_steps=5)
    if algo is REINFORCE:
        model = learn(REINFORCE, env, total_timesteps=30, baseline="value")
        assert np.isfinite(model.logger.name_to_value["train/value_loss"])
    else:
        model = learn(FQI, env, total_timesteps=40)
        buffer = model.replay_buffer
        assert buffer.timeouts[: buffer.size()].sum() == 40 // 5
        assert np.isfinite(model.logger.name_to_value["train/target_mean"])


# ---- the tabular methods: Discrete spaces that do not start at 0 ----------------------------------------------------


@pytest.mark.parametrize("algo", TABULAR)
def test_tabular_shifted_discrete_spaces(algo):
    env = make_vec_env(ShiftedSpacesEnv, n_envs=2, seed=0)
    model = make_model(algo, env, learning_rate=0.5, gamma=0.0)
    model.learn(2000)
    q = model.q_values([10, 11, 12])
    # gamma = 0: Q(s, a) = E[r | s, a]; action -1 is column 0
    np.testing.assert_allclose(q[1], [1.0, 0.0], atol=1e-6)
    actions, _ = model.predict(np.array([10, 11, 12]), deterministic=True)
    assert actions[1] == -1 and all(model.action_space.contains(int(a)) for a in actions)
