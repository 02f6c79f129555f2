"""
The wrappers of ``sb3_course.wrappers``: ``DiscretizeAction`` (Box -> Discrete) and ``OneHotObservation``
(Discrete -> one-hot Box): their mappings and errors, the env checkers, ``gym.make(env.spec)``, save/load of a model
trained on them, and the zoo's ``env_wrapper:`` through the real launcher.
"""

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers.launcher import output, run_module
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI
from sb3_course.wrappers import DiscretizeAction, OneHotObservation


class BoxActionEnv(gym.Env):
    """Observes the action it was given (to read the wrapper's mapping), 5 steps per episode."""

    def __init__(self, low: tuple[float, ...] = (-1.0, 0.0), high: tuple[float, ...] = (1.0, 3.0), dtype: Any = np.float32):
        self.action_space = spaces.Box(np.array(low, dtype=dtype), np.array(high, dtype=dtype), dtype=dtype)
        self.observation_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._steps = 0
        shape = self.observation_space.shape
        assert shape is not None
        return np.zeros(shape, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._steps += 1
        return np.asarray(action, dtype=np.float32), 0.0, False, self._steps >= 5, {}


WRAPPED_ENVS: dict[str, Callable[[], gym.Env]] = {
    "pendulum-grid": lambda: DiscretizeAction(gym.make("Pendulum-v1"), n_bins=5),
    "mountain-car-actions": lambda: DiscretizeAction(gym.make("MountainCarContinuous-v0"), actions=[-1.0, 0.0, 1.0]),
    "2d-grid": lambda: DiscretizeAction(BoxActionEnv(), n_bins=[3, 4]),
    "frozen-lake-one-hot": lambda: OneHotObservation(gym.make("FrozenLake-v1")),
}


# ------------------------------------------------------------------------------------------- DiscretizeAction


def test_pendulum_grid_includes_the_bounds():
    env = DiscretizeAction(gym.make("Pendulum-v1"), n_bins=5)
    assert env.action_space == spaces.Discrete(5)
    assert env.actions.dtype == np.float32 and env.actions.shape == (5, 1)
    assert env.actions.ravel().tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]
    assert [env.action(i).tolist() for i in range(5)] == [[-2.0], [-1.0], [0.0], [1.0], [2.0]]
    # the default grid: 5 values per dimension
    assert DiscretizeAction(gym.make("Pendulum-v1")).actions.ravel().tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]


def test_a_step_is_the_step_of_the_mapped_action():
    wrapped, raw = DiscretizeAction(gym.make("Pendulum-v1"), n_bins=5), gym.make("Pendulum-v1")
    assert np.array_equal(wrapped.reset(seed=0)[0], raw.reset(seed=0)[0])
    for index, torque in [(4, 2.0), (0, -2.0), (2, 0.0), (np.int64(3), 1.0), (np.array([1]), -1.0)]:
        obs, reward, *_ = wrapped.step(index)
        raw_obs, raw_reward, *_ = raw.step(np.array([torque], dtype=np.float32))
        assert np.array_equal(obs, raw_obs) and reward == raw_reward


def test_two_dimensional_grid():
    env = DiscretizeAction(BoxActionEnv(low=(-1.0, 0.0), high=(1.0, 3.0)), n_bins=[3, 4])
    assert env.action_space == spaces.Discrete(12)
    # the first dimension varies slowest (itertools.product)
    expected = [[a, b] for a in (-1.0, 0.0, 1.0) for b in (0.0, 1.0, 2.0, 3.0)]
    assert env.actions.tolist() == expected
    env.reset(seed=0)
    for index in (0, 5, 11):
        obs, *_ = env.step(index)
        assert obs.tolist() == expected[index]
    # an integer: the same number of values in every dimension
    assert DiscretizeAction(BoxActionEnv(), n_bins=3).action_space == spaces.Discrete(9)


def test_given_actions():
    env = DiscretizeAction(gym.make("MountainCarContinuous-v0"), actions=[-1.0, 0.0, 1.0])
    assert env.action_space == spaces.Discrete(3)
    assert env.actions.tolist() == [[-1.0], [0.0], [1.0]]
    points = [[-1.0, 3.0], [0.5, 0.5]]
    env_2d = DiscretizeAction(BoxActionEnv(), actions=np.array(points))
    assert env_2d.action_space == spaces.Discrete(2) and env_2d.actions.tolist() == points
    env_2d.reset(seed=0)
    assert env_2d.step(1)[0].tolist() == points[1]
    # infinite bounds: no grid, but given points are fine
    unbounded = DiscretizeAction(BoxActionEnv(low=(-np.inf,), high=(np.inf,)), actions=[-10.0, 10.0])
    assert unbounded.actions.ravel().tolist() == [-10.0, 10.0]


ERRORS = [
    (lambda: gym.make("CartPole-v1"), {}, r"DiscretizeAction needs a Box action space, got Discrete\(2\) \(env CartPole-v1\)"),
    (lambda: BoxActionEnv(low=(-np.inf,), high=(np.inf,)), {}, r"grid needs finite bounds, got Box\(-inf, inf"),
    (lambda: BoxActionEnv(low=(0,), high=(10,), dtype=np.int64), {}, "grid needs a floating-point Box"),
    (lambda: gym.make("Pendulum-v1"), {"n_bins": 1}, r"Invalid n_bins=1: expected an integer >= 2"),
    (lambda: gym.make("Pendulum-v1"), {"n_bins": 2.5}, r"Invalid n_bins=2\.5"),
    (lambda: gym.make("Pendulum-v1"), {"n_bins": True}, r"Invalid n_bins=True"),
    (BoxActionEnv, {"n_bins": [3]}, r"Invalid n_bins=\[3\]: .* one per dimension of Box\(\[-1\.  0\.\], \[1\. 3\.\], \(2,\)"),
    (BoxActionEnv, {"n_bins": [3, 1]}, r"Invalid n_bins=\[3, 1\]"),
    (lambda: gym.make("Pendulum-v1"), {"n_bins": 3, "actions": [-1, 1]}, "Give either n_bins or actions"),
    (lambda: gym.make("Pendulum-v1"), {"actions": [0.0]}, r"at least 2 points of shape \(1,\)"),
    (BoxActionEnv, {"actions": [0.0, 1.0]}, r"points of shape \(2,\) .* got an array of shape \(2,\)"),
    (BoxActionEnv, {"actions": [[0.0, 1.0], [0.0]]}, r"Invalid actions=\[\[0\.0, 1\.0\], \[0\.0\]\]: expected a list of"),
    (lambda: gym.make("Pendulum-v1"), {"actions": [-3.0, 0.0]}, r"the points \[\[-3\.0\]\] are not within the bounds"),
    (lambda: gym.make("Pendulum-v1"), {"actions": [np.nan, 0.0]}, r"the points \[\[nan\]\] are not within the bounds"),
    (lambda: gym.make("Pendulum-v1"), {"actions": [1.0, 1.0]}, "the points must be distinct"),
]


@pytest.mark.parametrize("make_env, kwargs, match", ERRORS)
def test_errors(make_env, kwargs, match):
    with pytest.raises(ValueError, match=match):
        DiscretizeAction(make_env(), **kwargs)


def test_invalid_action_index():
    env = DiscretizeAction(gym.make("Pendulum-v1"), n_bins=5)
    for action in (5, -1, 1.0, np.array([0, 1])):
        with pytest.raises(ValueError, match=r"Invalid action .*: expected an integer in \[0, 5\)"):
            env.action(action)


def test_grid_is_read_only():
    env = DiscretizeAction(gym.make("Pendulum-v1"), n_bins=3)
    with pytest.raises(ValueError, match="read-only"):
        env.actions[0] = 0.0
    env.action(0)[0] = 1.0  # a copy
    assert env.actions[0].tolist() == [-2.0]


# ------------------------------------------------------------------------------------------ OneHotObservation


def test_one_hot_observation():
    env = OneHotObservation(gym.make("FrozenLake-v1"))
    check_env(env)
    assert env.observation_space == spaces.Box(0.0, 1.0, (16,), np.float32)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.tolist() == [1.0] + [0.0] * 15
    obs, *_ = env.step(2)  # right (slippery: 0, 1 or 4)
    assert obs.sum() == 1.0 and np.argmax(obs) == env.unwrapped.s
    # a Discrete space with start != 0: index s - start
    space_env = gym.make("FrozenLake-v1")
    space_env.observation_space = spaces.Discrete(16, start=5)
    shifted = OneHotObservation(space_env)
    assert shifted.observation(7).tolist() == np.eye(16, dtype=np.float32)[2].tolist()


def test_one_hot_observation_from_the_zoo_and_vec_envs():
    # how the zoo applies `env_wrapper: sb3_course.wrappers.OneHotObservation`
    from rl_zoo3.utils import get_wrapper_class

    wrapper = get_wrapper_class({"env_wrapper": "sb3_course.wrappers.OneHotObservation"})
    assert wrapper is not None
    vec_env = make_vec_env("GridWorld-v0", n_envs=2, seed=0, wrapper_class=wrapper)
    obs = vec_env.reset()
    assert obs.shape == (2, 16) and obs.dtype == np.float32 and obs.sum(axis=1).tolist() == [1.0, 1.0]


def test_one_hot_observation_rejects_other_spaces():
    with pytest.raises(ValueError, match=r"OneHotObservation needs a Discrete observation space, got Box.*CartPole-v1"):
        OneHotObservation(gym.make("CartPole-v1"))


# -------------------------------------------------------------------------------------- both wrappers


@pytest.mark.parametrize("name", list(WRAPPED_ENVS))
def test_env_checkers(name):
    env = WRAPPED_ENVS[name]()
    check_env(env)
    gym_check_env(env, skip_render_check=True)


@pytest.mark.parametrize("name", [name for name in WRAPPED_ENVS if name != "2d-grid"])
def test_spec_recreates_the_wrapper(name):
    env = WRAPPED_ENVS[name]()
    assert env.spec is not None
    for spec in (env.spec, EnvSpec.from_json(env.spec.to_json())):
        remade = gym.make(spec)
        assert type(remade) is type(env)
        assert remade.action_space == env.action_space and remade.observation_space == env.observation_space
        if isinstance(env, DiscretizeAction):
            assert isinstance(remade, DiscretizeAction)
            assert np.array_equal(remade.actions, env.actions)


# Tiny budgets: a few hundred steps, real gradient steps
ALGOS: dict[str, tuple[type[BaseAlgorithm], dict[str, Any]]] = {
    "dqn": (
        DQN,
        dict(learning_starts=100, train_freq=4, buffer_size=1000, batch_size=32, target_update_interval=100),
    ),
    "fqi": (FQI, dict(train_freq=100, n_iterations=2, gradient_steps=10, buffer_size=1000, batch_size=32)),
}
SAVE_LOAD_CASES = [
    ("dqn", "pendulum-grid"),
    ("fqi", "pendulum-grid"),
    ("dqn", "mountain-car-actions"),
    ("fqi", "mountain-car-actions"),
    ("dqn", "frozen-lake-one-hot"),
    ("fqi", "frozen-lake-one-hot"),
]


@pytest.mark.parametrize("algo, name", SAVE_LOAD_CASES)
def test_save_load(tmp_path: Path, algo: str, name: str):
    algo_class, kwargs = ALGOS[algo]
    env = WRAPPED_ENVS[name]()
    model = algo_class("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu", **kwargs)
    model.learn(300)
    assert model._n_updates > 0
    if isinstance(env, OneHotObservation):
        assert isinstance(env.observation_space, spaces.Box)
        obs = np.eye(env.observation_space.shape[0], dtype=np.float32)
    else:
        env.observation_space.seed(0)
        obs = np.array([env.observation_space.sample() for _ in range(16)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")

    # loaded with an env re-created from the spec: SB3 checks that its spaces are the saved ones
    assert env.spec is not None
    loaded = algo_class.load(tmp_path / "model.zip", env=gym.make(env.spec), device="cpu")
    assert loaded.action_space == env.action_space and isinstance(loaded.action_space, spaces.Discrete)
    assert loaded.observation_space == env.observation_space
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    with th.no_grad():
        obs_tensor = th.as_tensor(obs)
        assert th.equal(model.policy.q_net(obs_tensor), loaded.policy.q_net(obs_tensor))  # type: ignore[operator]
    # the loaded model keeps acting on the wrapped env
    vec_env = loaded.get_env()
    assert vec_env is not None
    vec_env.reset()
    first_obs = vec_env.reset()
    assert isinstance(first_obs, np.ndarray)
    vec_env.step(loaded.predict(first_obs, deterministic=True)[0])


def test_zoo_wrapper_with_kwargs():
    # how the zoo applies `env_wrapper: [{sb3_course.wrappers.DiscretizeAction: {n_bins: 5}}]`
    from rl_zoo3.utils import get_wrapper_class

    wrapper = get_wrapper_class({"env_wrapper": [{"sb3_course.wrappers.DiscretizeAction": {"n_bins": 3}}]})
    assert wrapper is not None
    vec_env = make_vec_env("Pendulum-v1", n_envs=2, seed=0, wrapper_class=wrapper)
    assert vec_env.action_space == spaces.Discrete(3)
    assert vec_env.get_attr("actions")[0].ravel().tolist() == [-2.0, 0.0, 2.0]


# ------------------------------------------------------------------------------------------ the launcher

# a DQN entry of a zoo yml, without its env_wrapper
ZOO_ENTRY = """
n_timesteps: 300
policy: 'MlpPolicy'
learning_starts: 100
buffer_size: 1000
batch_size: 32
train_freq: 4
target_update_interval: 100
policy_kwargs: "dict(net_arch=[16])"
"""
ZOO_CASES = {
    "discretize": ("Pendulum-v1", {"sb3_course.wrappers.DiscretizeAction": {"n_bins": 5}}, "action_space", spaces.Discrete(5)),
    "one-hot": ("FrozenLake-v1", "sb3_course.wrappers.OneHotObservation", "observation_space", spaces.Box(0, 1, (16,))),
}


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    proc = run_module(*args, cwd=cwd)
    assert proc.returncode == 0, f"{' '.join(args)}\n{output(proc)}"
    return proc


@pytest.mark.parametrize("case", list(ZOO_CASES))
def test_env_wrapper_from_a_zoo_yml(tmp_path: Path, case: str):
    env_id, wrapper, space_name, space = ZOO_CASES[case]
    conf = tmp_path / "dqn.yml"
    conf.write_text(yaml.safe_dump({env_id: {**yaml.safe_load(ZOO_ENTRY), "env_wrapper": [wrapper]}}))
    common = ["--algo", "dqn", "--env", env_id, "-f", str(tmp_path / "logs")]
    _run(["train", *common, "-n", "300", "--conf-file", str(conf), "--seed", "0", "--num-threads", "1"], tmp_path)
    run_dir = tmp_path / "logs" / "dqn" / f"{env_id}_1"
    config = yaml.load((run_dir / env_id / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["env_wrapper"] == [wrapper]
    model = DQN.load(run_dir / f"{env_id}.zip", device="cpu", buffer_size=1)
    assert getattr(model, space_name) == space
    # enjoy re-creates the wrapped env from the saved config
    _run(["enjoy", *common, "--exp-id", "1", "-n", "20", "--no-render", "--num-threads", "1"], tmp_path)
