"""
``predict`` of our five algorithms, adapted from SB3's tests/test_predict.py: single and batched observations, VecEnv
observations, every action space each algorithm supports, deterministic vs stochastic (epsilon-greedy) actions,
devices, and the Q-values of the value-based methods.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import DEFAULT_ENV, MODEL_LIST, TABULAR, make_model
from helpers.asserts import assert_valid_action
from helpers.envs import SpaceEnv
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_course import FQI, REINFORCE

ACTION_SPACES = {
    "discrete": spaces.Discrete(3),
    "box32": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float32),
    "box64": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float64),
    "box2d": spaces.Box(-0.5, 0.5, shape=(2, 2), dtype=np.float32),
    "multidiscrete": spaces.MultiDiscrete([2, 3, 4]),
    "multibinary": spaces.MultiBinary(3),
}
# the action spaces each algorithm supports
SUPPORTED: dict[type[BaseAlgorithm], list[str]] = {
    REINFORCE: ["discrete", "box32", "box64", "box2d", "multidiscrete", "multibinary"],
    FQI: ["discrete", "box32", "box64", "box2d"],
    **{algo: ["discrete"] for algo in TABULAR},
}
PREDICT_CASES = [(algo, name) for algo in MODEL_LIST for name in SUPPORTED[algo]]
BOX_OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
DISCRETE_OBS = spaces.Discrete(5)


def case_id(case: Any) -> str:
    return case.__name__ if isinstance(case, type) else str(case)


def observation_space(algo: type[BaseAlgorithm]) -> spaces.Space:
    return DISCRETE_OBS if algo in TABULAR else BOX_OBS


def space_env(algo: type[BaseAlgorithm], action_space: spaces.Space) -> SpaceEnv:
    # (REINFORCE: episodes of 5 steps, two updates in 20 steps)
    return SpaceEnv(observation_space(algo), action_space, ep_length=5 if algo is REINFORCE else 10)


def trained(algo: type[BaseAlgorithm], action_space: spaces.Space) -> Any:
    """A model that learned a few steps on random observations."""
    if algo is FQI:
        model = make_model(FQI, space_env(algo, action_space), train_freq=30, gradient_steps=5, batch_size=8)
        model.learn(60)
        assert model._n_iterations == 4
        return model
    model = make_model(algo, space_env(algo, action_space))
    model.learn(20)
    return model


def sample_batch(space: spaces.Space, n: int, seed: int = 0) -> np.ndarray:
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


@pytest.mark.parametrize("algo, name", PREDICT_CASES, ids=case_id)
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_single_observation(algo, name, deterministic):
    action_space = ACTION_SPACES[name]
    model = trained(algo, action_space)
    env = space_env(algo, action_space)
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        action, state = model.predict(obs, deterministic=deterministic)
        assert state is None
        assert_valid_action(action, action_space)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()


@pytest.mark.parametrize("algo, name", PREDICT_CASES, ids=case_id)
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_vec_env(algo, name, deterministic):
    action_space = ACTION_SPACES[name]
    model = make_model(algo, space_env(algo, action_space))
    vec_env = make_vec_env(lambda: space_env(algo, action_space), n_envs=3, seed=1)
    obs = vec_env.reset()
    for _ in range(6):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert isinstance(actions, np.ndarray)
        assert actions.shape == (3, *action_space.shape)
        for action in actions:
            assert action_space.contains(action), f"{action!r} is not in {action_space}"
        if isinstance(action_space, spaces.Box):
            assert actions.dtype == action_space.dtype
        obs, _, _, _ = vec_env.step(actions)


EPSILON_GREEDY_CASES = [(algo, name) for algo, name in PREDICT_CASES if algo is not REINFORCE]


@pytest.mark.parametrize("algo, name", EPSILON_GREEDY_CASES, ids=case_id)
@pytest.mark.parametrize("exploration_rate", [0.0, 0.5, 1.0])
def test_predict_with_exploration(algo, name, exploration_rate):
    """Epsilon-greedy actions, single and batched, are valid actions whatever epsilon."""
    action_space = ACTION_SPACES[name]
    model = trained(algo, action_space)
    model.exploration_rate = exploration_rate
    obs_space = observation_space(algo)
    for deterministic in (True, False):
        for obs in sample_batch(obs_space, 5):
            action, state = model.predict(obs, deterministic=deterministic)
            assert state is None
            assert_valid_action(action, action_space)
        batch = sample_batch(obs_space, 6, seed=1)
        actions, _ = model.predict(batch, deterministic=deterministic)
        assert isinstance(actions, np.ndarray) and actions.shape == (6, *action_space.shape)
        assert all(action_space.contains(action) for action in actions)
        if isinstance(action_space, spaces.Box):
            assert actions.dtype == action_space.dtype
        else:
            assert np.issubdtype(actions.dtype, np.integer)


# (FQI's greedy Box actions come from CEM's random search: not the same twice)
DETERMINISTIC_CASES = [(algo, name) for algo, name in PREDICT_CASES if algo is not FQI or name == "discrete"]


@pytest.mark.parametrize("algo, name", DETERMINISTIC_CASES, ids=case_id)
def test_deterministic_vs_stochastic(algo, name):
    """
    The greedy action (the mode of the distribution) is the same every time; samples from a near-uniform initial
    policy, or epsilon-greedy actions with epsilon 1, are not; with epsilon 0 they are the greedy ones.
    """
    action_space = ACTION_SPACES[name]
    model = trained(algo, action_space)
    epsilon_greedy = algo is not REINFORCE
    if epsilon_greedy:
        model.exploration_rate = 1.0
    obs = np.repeat(sample_batch(observation_space(algo), 1), 64, axis=0)
    deterministic, _ = model.predict(obs, deterministic=True)
    assert (deterministic == deterministic[0]).all()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], deterministic)
    stochastic, _ = model.predict(obs, deterministic=False)
    assert not (stochastic == stochastic[0]).all()
    if epsilon_greedy:
        assert deterministic[0] == model.q_values(obs[:1]).argmax()
        model.exploration_rate = 0.0
        np.testing.assert_array_equal(model.predict(obs, deterministic=False)[0], deterministic)


def value_model(algo: type[BaseAlgorithm]) -> Any:
    if algo is FQI:
        return trained(FQI, ACTION_SPACES["discrete"])
    model = make_model(algo)
    model.learn(1000)
    return model


@pytest.mark.parametrize("algo", [FQI, *TABULAR])
def test_q_values(algo):
    """q_values: one row of Q(s, .) per observation, whose argmax is the greedy action; epsilon-greedy predict."""
    model = value_model(algo)
    n_actions = model.action_space.n
    obs = sample_batch(model.observation_space, 16)
    q_values = model.q_values(obs)
    assert isinstance(q_values, np.ndarray) and q_values.shape == (16, n_actions) and np.isfinite(q_values).all()
    greedy, _ = model.predict(obs, deterministic=True)
    assert all(model.action_space.contains(a) for a in greedy.tolist())
    np.testing.assert_array_equal(q_values.argmax(axis=1), greedy)
    assert model.q_values(obs[0]).shape == (1, n_actions)
    # epsilon-greedy with deterministic=False, as SB3's DQN
    model.exploration_rate = 0.0
    if algo is FQI:
        np.testing.assert_array_equal(model.predict(obs)[0], greedy)
        with pytest.raises(ValueError, match="Discrete"):
            trained(FQI, ACTION_SPACES["box32"]).q_values(obs)
        return
    # (the tabular methods break greedy ties at random there: a best action, not always the first one)
    np.testing.assert_array_equal(q_values[np.arange(16), model.predict(obs)[0]], q_values.max(axis=1))
    # the tabular methods on FrozenLake: 16 states, 4 actions
    single, state = model.predict(3, deterministic=True)
    assert state is None
    assert isinstance(single, np.ndarray) and single.shape == () and model.action_space.contains(int(single))
    batch, _ = model.predict(np.arange(16), deterministic=True)
    assert batch.shape == (16,) and batch.dtype == np.int64 and all(model.action_space.contains(int(a)) for a in batch)
    np.testing.assert_array_equal(batch, model.q_values(np.arange(16)).argmax(axis=1))
    model.exploration_rate = 1.0
    np.random.seed(0)
    random_actions = model.predict(np.zeros(4000, dtype=np.int64))[0]
    assert np.bincount(random_actions, minlength=4) == pytest.approx([1000] * 4, rel=0.1)
    with pytest.raises(ValueError, match="not all in the observation space"):
        model.q_values([16])


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("device", ["cpu", "auto"])
def test_predict_device(algo, device):
    model = make_model(algo, device=device)
    model.learn(50)
    env = model.get_env()
    assert env is not None
    obs = env.reset()
    action, _ = model.predict(obs)
    assert action.shape == (1,)
    assert env.action_space.contains(action[0])
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == ()
    assert env.action_space.contains(single)


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_auto_wrap(algo):
    """A gym env is wrapped into a VecEnv."""
    model = make_model(algo, gym.make(DEFAULT_ENV[algo]))
    assert isinstance(model.get_env(), VecEnv)
    assert model.get_env().num_envs == 1
    model.learn(20)


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_predict_wrong_shape(algo):
    model = make_model(algo, space_env(algo, spaces.Discrete(3)))
    with pytest.raises(ValueError, match="Unexpected observation shape"):
        model.predict(np.zeros((2, 4), dtype=np.float32))


DICT_OBS = spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(4)})


DICT_CASES = [(REINFORCE, spaces.MultiDiscrete([3, 2])), (FQI, spaces.Discrete(3))]


@pytest.mark.parametrize("algo, action_space", DICT_CASES, ids=case_id)
def test_predict_dict_observation(algo, action_space):
    model = make_model(algo, SpaceEnv(DICT_OBS, action_space))
    model.learn(20)
    obs = DICT_OBS.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert_valid_action(action, action_space)
    vec_env = DummyVecEnv([lambda: SpaceEnv(DICT_OBS, action_space)] * 2)
    actions, _ = model.predict(vec_env.reset(), deterministic=False)
    assert actions.shape == (2, *action_space.shape)
    assert all(action_space.contains(action) for action in actions)


NON_BOX_CASES = [
    *[
        (algo, obs_space)
        for algo in (REINFORCE, FQI)
        for obs_space in (DISCRETE_OBS, spaces.MultiDiscrete([3, 4]), spaces.MultiBinary(4))
    ],
    *[(algo, DISCRETE_OBS) for algo in TABULAR],
]


@pytest.mark.parametrize("algo, obs_space", NON_BOX_CASES, ids=case_id)
def test_predict_non_box_observation(algo, obs_space):
    action_space = spaces.Discrete(2)
    model = make_model(algo, SpaceEnv(obs_space, action_space))
    obs = obs_space.sample()
    action, _ = model.predict(obs)
    assert action.shape == ()
    assert action_space.contains(action)
    batch = np.stack([obs_space.sample() for _ in range(5)])
    actions, _ = model.predict(batch)
    assert actions.shape == (5,)


def test_reinforce_stochastic_box_action_is_clipped():
    """Gaussian samples are clipped to the bounds of the action space by predict (SB3's behaviour)."""
    action_space = spaces.Box(-0.1, 0.1, shape=(4,), dtype=np.float32)
    model = make_model(REINFORCE, space_env(REINFORCE, action_space), policy_kwargs=dict(net_arch=[16], log_std_init=1.0))
    obs = np.repeat(BOX_OBS.sample()[None], 64, axis=0)
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.min() == pytest.approx(-0.1) and actions.max() == pytest.approx(0.1)
    assert all(action_space.contains(action) for action in actions)
