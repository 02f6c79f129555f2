"""
What several test files share, defined once (imported as ``from helpers import ...``: pytest puts tests/ on the path):
the table of our algorithms the generic tests are parametrized over, toy envs, recording callbacks, asserts, a
hand-made offline dataset and the helpers that run the launcher in a subprocess.
"""

import contextlib
import copy
import csv
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common import buffers
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from torch import nn

from sb3_course import FQI, REINFORCE, SARSA, ExpectedSARSA, QLearning

# ---- our algorithms -------------------------------------------------------------------------------------------------

# the five algorithms every generic test is parametrized over (where it applies), as SB3's tests/ MODEL_LIST
MODEL_LIST: list[type[BaseAlgorithm]] = [REINFORCE, FQI, QLearning, SARSA, ExpectedSARSA]
TABULAR: list[type[BaseAlgorithm]] = [QLearning, SARSA, ExpectedSARSA]
# their names in the launcher (``--algo``)
ZOO_NAMES: dict[type[BaseAlgorithm], str] = {
    REINFORCE: "reinforce",
    FQI: "fqi",
    QLearning: "qlearning",
    SARSA: "sarsa",
    ExpectedSARSA: "expected_sarsa",
}
# the tiny hyperparameters of the generic tests: a few hundred steps learn something, in well under a second
TINY: dict[type[BaseAlgorithm], dict[str, Any]] = {
    REINFORCE: dict(n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0),
    FQI: dict(
        train_freq=100,
        n_iterations=2,
        gradient_steps=10,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    ),
    **{algo: dict(learning_rate=0.2, gamma=0.9, exploration_fraction=0.5, seed=0) for algo in TABULAR},
}
# the env of the generic tests: a toy-text one for the tabular methods (Discrete observations)
DEFAULT_ENV: dict[type[BaseAlgorithm], str] = {
    REINFORCE: "CartPole-v1",
    FQI: "CartPole-v1",
    **{algo: "FrozenLake-v1" for algo in TABULAR},
}
# keys every update logs, finite
LOSS_KEYS: dict[type[BaseAlgorithm], tuple[str, ...]] = {
    REINFORCE: ("train/policy_loss", "train/entropy", "train/grad_norm"),
    FQI: ("train/loss", "train/q_mean", "train/target_mean"),
    **{algo: ("train/td_error",) for algo in TABULAR},
}


def policy_for(algo: type[BaseAlgorithm], observation_space: spaces.Space | None) -> str:
    """:return: the policy alias of ``algo`` for ``observation_space``"""
    if algo in TABULAR:
        return "TabularPolicy"
    return "MultiInputPolicy" if isinstance(observation_space, spaces.Dict) else "MlpPolicy"


def make_model(algo: type[BaseAlgorithm], env: GymEnv | str | None = None, **kwargs: Any) -> Any:
    """
    ``algo`` with its tiny hyperparameters (``TINY``) updated by ``kwargs``, on ``env`` (default: ``DEFAULT_ENV``).

    :return: the model, not trained (typed ``Any``: the tests use the attributes of each algorithm)
    """
    env = DEFAULT_ENV[algo] if env is None else env
    # (the env ids of the tests have no Dict observations)
    observation_space = None if isinstance(env, str) else env.observation_space
    # (a copy: SB3 writes into policy_kwargs)
    params = {**copy.deepcopy(TINY[algo]), **kwargs}
    return algo(policy_for(algo, observation_space), env, **params)


def tabular_model(algo: type[BaseAlgorithm], env: GymEnv | str = "FrozenLake-v1", n_envs: int = 1, **kwargs: Any) -> Any:
    """``make_model`` of a tabular method; an env id is made into ``n_envs`` envs seeded with 0."""
    if isinstance(env, str):
        env = make_vec_env(env, n_envs=n_envs, seed=0)
    return make_model(algo, env, **kwargs)


def first_coordinate(action: Any) -> float:
    """The first coordinate of an action of any space, as a float (a reward that depends on the action)."""
    return float(np.asarray(action, dtype=np.float64).ravel()[0])


# ---- envs -----------------------------------------------------------------------------------------------------------


class SpaceEnv(gym.Env):
    """
    Random observations of any space, reward the first coordinate of the action; asserts that every action it receives
    belongs to its action space, and counts the steps.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, ep_length: int = 10):
        self.observation_space = observation_space
        self.action_space = action_space
        self.ep_length = ep_length
        self.t = 0
        self.n_steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        assert self.action_space.contains(action), f"{action!r} is not in {self.action_space}"
        self.t += 1
        self.n_steps += 1
        return self.observation_space.sample(), first_coordinate(action), self.t >= self.ep_length, False, {}


class ShiftedSpacesEnv(gym.Env):
    """``Discrete(3, start=10)`` observations, ``Discrete(2, start=-1)`` actions; reward 1 for action -1 in state 11."""

    def __init__(self) -> None:
        self.observation_space = spaces.Discrete(3, start=10)
        self.action_space = spaces.Discrete(2, start=-1)
        self.s = 10

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        assert self.action_space.contains(action), action
        reward = float(self.s == 11 and action == -1)
        self.s = int(self.np_random.integers(10, 13))
        return self.s, reward, False, False, {}


class NanAfterEnv(gym.Env):
    """Observations ``[a, a]`` (``a`` the first action coordinate), then a NaN (or inf) one at step ``bad_step``."""

    def __init__(
        self,
        action_space: spaces.Space | None = None,
        bad_step: int = 1_000_000,
        bad_value: float = np.nan,
        ep_length: int = 5,
    ):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32) if action_space is None else action_space
        self.bad_step = bad_step
        self.bad_value = bad_value
        self.ep_length = ep_length
        self.n_steps = 0
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        self.n_steps += 1
        obs = np.full(2, first_coordinate(action), dtype=np.float32)
        if self.n_steps == self.bad_step:
            obs[0] = self.bad_value
        return obs, -(first_coordinate(action) ** 2), self.t >= self.ep_length, False, {}


class NeverEndingEnv(gym.Env):
    """Reward 1 forever, constant observation: V(s) = 1 / (1 - gamma) for an infinite horizon."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(1, dtype=np.float32), 1.0, False, False, {}


class CountSteps(gym.Wrapper):
    """Counts the calls of ``step`` (and ``reset``) of the wrapped env."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.n_steps = 0
        self.n_resets = 0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        self.n_steps += 1
        return super().step(action)

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        self.n_resets += 1
        return super().reset(**kwargs)


class StepLog(gym.Wrapper):
    """Records every episode the env runs: the observations, the actions it received, rewards and the end flags."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = super().reset(**kwargs)
        self.episodes.append(dict(observations=[obs], actions=[], rewards=[], terminated=False, truncated=False))
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        episode = self.episodes[-1]
        episode["observations"].append(obs)
        episode["actions"].append(np.array(action))
        episode["rewards"].append(reward)
        episode["terminated"], episode["truncated"] = terminated, truncated
        return obs, reward, terminated, truncated, info

    def finished(self) -> list[dict[str, Any]]:
        return [episode for episode in self.episodes if episode["terminated"] or episode["truncated"]]


class RewardedChainEnv(gym.Env):
    """
    States 0 -> 1 -> 2 -> 3 (terminal) whatever the action; reward 1 for the second action, 0 for the first. No spec.

    :param action_start: the first action (``Discrete(2, start=action_start)``)
    """

    observation_space = spaces.Discrete(4)

    def __init__(self, action_start: int = 0):
        self.action_space = spaces.Discrete(2, start=action_start)
        self.action_start = action_start

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.state = 0
        return self.state, {}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict]:
        self.state += 1
        return self.state, float(action == self.action_start + 1), self.state == 3, False, {}


def logged_env(env_id: str = "CartPole-v1", seed: int = 0, **make_kwargs: Any) -> DummyVecEnv:
    """A one-env eval env whose episodes are recorded by a ``StepLog`` (see ``step_log``)."""
    env = DummyVecEnv([lambda: Monitor(StepLog(gym.make(env_id, **make_kwargs)))])
    env.seed(seed)
    return env


def step_log(env: VecEnv, index: int = 0) -> StepLog:
    """:return: the ``StepLog`` layer of sub-env ``index`` (of the ``DummyVecEnv`` under the vec env wrappers)"""
    layer = vec_env_of(env).envs[index]
    while not isinstance(layer, StepLog):
        layer = layer.env  # type: ignore[attr-defined]
    return layer


def logged_episodes(env: VecEnv) -> list[dict[str, Any]]:
    """Every episode with at least one step that the ``StepLog`` sub-envs of ``env`` ran (the base ``DummyVecEnv``)."""
    return [episode for i in range(env.num_envs) for episode in step_log(env, i).episodes if episode["actions"]]


def dataset_episodes(dataset_id: str) -> list[Any]:
    """The episodes of a local Minari dataset."""
    import minari

    return list(minari.load_dataset(dataset_id).iterate_episodes())


# ---- callbacks and logging ------------------------------------------------------------------------------------------


class StopAfter(BaseCallback):
    """Returns False at its ``n_calls``-th call; counts the calls that come after it (there must be none)."""

    def __init__(self, n_calls: int):
        super().__init__()
        self.stop_at = n_calls
        self.calls_after_stop = 0

    def _on_step(self) -> bool:
        if self.n_calls > self.stop_at:
            self.calls_after_stop += 1
        return self.n_calls < self.stop_at


class Recorder(BaseCallback):
    """Records copies of some locals of the collection loop at every step, and the policy's training mode then."""

    def __init__(self, *names: str):
        super().__init__()
        self.names = names
        self.records: list[dict[str, Any]] = []
        self.modes: list[bool] = []

    def _on_step(self) -> bool:
        self.records.append({name: np.array(self.locals[name], copy=True) for name in self.names})
        self.modes.append(self.model.policy.training)
        return True

    def stacked(self, name: str) -> np.ndarray:
        """:return: the recorded values of ``name``, concatenated over the steps"""
        return np.concatenate([record[name] for record in self.records])


class PredictEveryStep(BaseCallback):
    """Calls predict in the middle of the rollouts (as EvalCallback does)."""

    def _on_step(self) -> bool:
        self.model.predict(self.locals["new_obs"], deterministic=True)
        return True


class CaptureWriter(KVWriter):
    """Keeps every dump of the logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))

    def close(self) -> None:
        pass


def read_progress(folder: Path) -> list[dict[str, str]]:
    """The rows of the ``progress.csv`` of a logger configured with ``["csv"]``."""
    with open(folder / "progress.csv") as f:
        return list(csv.DictReader(f))


def learn_logged(
    model: BaseAlgorithm, total_timesteps: int, callback: BaseCallback | None = None, dump_at_end: bool = True
) -> dict[str, list[Any]]:
    """
    ``model.learn(total_timesteps, log_interval=1)`` with a logger that keeps every dump.

    :param dump_at_end: dump what was recorded after the last dump too
    :return: every value logged, by key, in the order of the dumps
    """
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(total_timesteps, callback=callback, log_interval=1)
    if dump_at_end:
        model.logger.dump(model.num_timesteps)
    logged: dict[str, list[Any]] = {}
    for dump in writer.dumps:
        for key, value in dump.items():
            logged.setdefault(key, []).append(value)
    return logged


# ---- asserts --------------------------------------------------------------------------------------------------------


def cpu_state_dict(module: nn.Module) -> dict[str, th.Tensor]:
    return {name: tensor.detach().cpu().clone() for name, tensor in module.state_dict().items()}


def assert_same_state(expected: Any, actual: Any, where: str = "") -> None:
    """Recursive equality of (optimizer) state dicts: tensors with allclose, the rest with ==."""
    if isinstance(expected, th.Tensor):
        assert isinstance(actual, th.Tensor), where
        assert th.allclose(expected.cpu().float(), actual.cpu().float()), where
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and set(expected) == set(actual), where
        for key in expected:
            assert_same_state(expected[key], actual[key], f"{where}/{key}")
    elif isinstance(expected, list | tuple):
        assert len(expected) == len(actual), where
        for i, (item, other) in enumerate(zip(expected, actual, strict=True)):
            assert_same_state(item, other, f"{where}[{i}]")
    else:
        assert expected == actual, where


def assert_valid_action(action: Any, action_space: spaces.Space) -> None:
    """A single action as predict returns it: an array of the space's shape, in the space, of the space's dtype kind."""
    assert isinstance(action, np.ndarray)
    assert action.shape == action_space.shape
    assert action_space.contains(action), f"{action!r} is not in {action_space}"
    if isinstance(action_space, spaces.Box):
        # SB3: the action keeps the dtype of the action space (float64 included)
        assert action.dtype == action_space.dtype
    elif isinstance(action_space, spaces.Discrete | spaces.MultiDiscrete):
        assert np.issubdtype(action.dtype, np.integer)


def assert_finite_parameters(model: BaseAlgorithm) -> None:
    for name, param in model.policy.named_parameters():
        assert th.isfinite(param).all(), name


def greedy(model: Any, obs: Any) -> np.ndarray:
    """The deterministic action; CEM samples from torch's global generator: the same seed for every model compared."""
    th.manual_seed(123)
    return model.predict(obs, deterministic=True)[0]


# ---- networks -------------------------------------------------------------------------------------------------------


class FlattenBatchNormDropoutExtractor(BaseFeaturesExtractor):
    """SB3's test extractor (flatten, batch norm, dropout) that also records the mode of each of its calls."""

    def __init__(self, observation_space: spaces.Space):
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.flatten = nn.Flatten()
        self.batch_norm = nn.BatchNorm1d(self._features_dim)
        self.dropout = nn.Dropout(0.5)
        # (training, grad enabled, batch size) of every forward
        self.calls: list[tuple[bool, bool, int]] = []

    def forward(self, observations: th.Tensor) -> th.Tensor:
        self.calls.append((self.training, th.is_grad_enabled(), len(observations)))
        return self.dropout(self.batch_norm(self.flatten(observations)))


def set_linear(layer: nn.Module, weight: Any, bias: Any) -> None:
    """Set a ``Linear`` layer's weight and bias by hand (reshaped to the layer's)."""
    assert isinstance(layer, nn.Linear)
    with th.no_grad():
        layer.weight.copy_(th.as_tensor(np.asarray(weight, dtype=np.float32).reshape(layer.weight.shape)))
        layer.bias.copy_(th.as_tensor(np.asarray(bias, dtype=np.float32).reshape(layer.bias.shape)))


# ---- a hand-made offline dataset ------------------------------------------------------------------------------------

OBS_SPACE_2D = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
# (s, a, r, s', done, timeout): a transition inside an episode, a termination, truncations (which bootstrap),
# and done with timeout=False although the episode also hit its limit (terminated and truncated: terminal)
ROWS = [
    ((0.1, 0.2), 0, 1.0, (0.3, -0.4), False, False),
    ((0.3, -0.4), 2, 0.5, (-0.5, 0.6), True, False),
    ((0.7, 0.1), 1, -1.0, (0.2, 0.9), True, True),
    ((-0.2, -0.8), 0, 2.0, (0.9, -0.9), False, False),
    ((0.4, 0.4), 1, 0.0, (-0.6, -0.1), True, True),
    ((-0.9, 0.5), 2, 0.25, (0.5, 0.5), True, False),
]
# the scaled Box action stored for each row (in [-1, 1]^2)
BOX_ACTIONS = [(-1.0, 0.5), (0.2, -0.3), (1.0, 1.0), (-0.5, 0.0), (0.0, -1.0), (0.7, 0.9)]
DISCRETE_3 = spaces.Discrete(3)
# asymmetric bounds: the buffer holds actions scaled to [-1, 1]
BOX_2D = spaces.Box(low=np.array([0.0, -2.0], dtype=np.float32), high=np.array([4.0, 2.0], dtype=np.float32))


class NeverStepped(gym.Env):
    """Holds the spaces of a dataset; an offline algorithm may reset it but never step it."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        assert isinstance(self.observation_space, spaces.Box)
        return np.zeros(self.observation_space.shape, dtype=self.observation_space.dtype), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        raise AssertionError("offline FQI stepped the env")


def hand_made_buffer(action_space: spaces.Space, n_envs: int = 1) -> ReplayBuffer:
    """The ROWS, added as SB3's off-policy algorithms add them (Box actions already scaled)."""
    # (buffer_size counts transitions over all envs)
    buffer = ReplayBuffer(len(ROWS), OBS_SPACE_2D, action_space, device="cpu", n_envs=n_envs)
    for start in range(0, len(ROWS), n_envs):
        rows = list(range(start, start + n_envs))
        obs = np.array([ROWS[i][0] for i in rows], dtype=np.float32)
        next_obs = np.array([ROWS[i][3] for i in rows], dtype=np.float32)
        if isinstance(action_space, spaces.Discrete):
            actions = np.array([[ROWS[i][1]] for i in rows])
        else:
            actions = np.array([BOX_ACTIONS[i] for i in rows], dtype=np.float32)
        rewards = np.array([ROWS[i][2] for i in rows], dtype=np.float32)
        dones = np.array([ROWS[i][4] for i in rows])
        infos = [{"TimeLimit.truncated": ROWS[i][5]} for i in rows]
        buffer.add(obs, next_obs, actions, rewards, dones, infos)
    assert buffer.full
    return buffer


def hand_made_fqi(action_space: spaces.Space, n_envs: int = 1, gamma: float = 0.9, **kwargs: Any) -> FQI:
    """An offline FQI on the hand-made dataset, with linear Q-functions (no hidden layer) whose weights can be set."""
    params: dict[str, Any] = dict(
        dataset=hand_made_buffer(action_space, n_envs),
        gamma=gamma,
        n_iterations=1,
        gradient_steps=3,
        batch_size=4,
        learning_rate=1e-2,
        policy_kwargs=dict(net_arch=[]),
        device="cpu",
        seed=0,
    )
    if isinstance(action_space, spaces.Box):
        # wide first CEM distribution: the corners, where a linear Q is maximal, are sampled (clipped) every time
        params["policy_kwargs"] = dict(net_arch=[], cem_initial_std=3.0, cem_population=64)
    params.update(kwargs)
    return FQI("MlpPolicy", NeverStepped(OBS_SPACE_2D, action_space), **params)


def hand_made_batch_norm_fqi(kind: str, **kwargs: Any) -> FQI:
    """``hand_made_fqi`` whose networks have a ``FlattenBatchNormDropoutExtractor`` (``kind``: discrete or box)."""
    action_space = DISCRETE_3 if kind == "discrete" else BOX_2D
    policy_kwargs: dict[str, Any] = dict(net_arch=[8], features_extractor_class=FlattenBatchNormDropoutExtractor)
    if kind == "box":
        policy_kwargs.update(cem_population=8, cem_iterations=2)
    return hand_made_fqi(action_space, policy_kwargs=policy_kwargs, **kwargs)


# ---- an FQI whose hyperparameters are all away from their defaults (save / load, datasets, collection models) ------

FQI_EP_LENGTH = 20
FQI_HYPERPARAMETERS: dict[str, Any] = dict(
    n_iterations=2,
    gradient_steps=7,
    double_q=True,
    reset_each_iteration=True,
    loss="mse",
    gamma=0.8,
    max_grad_norm=3.0,
    target_batch_size=4096,
    exploration_fraction=0.3,
    exploration_initial_eps=0.9,
    exploration_final_eps=0.02,
    collection_policy="epsilon_greedy",
)


def identity_env(kind: str, ep_length: int, n_envs: int | None = None) -> GymEnv:
    """IdentityEnv(4) or IdentityEnvBox; with ``n_envs``, a VecEnv of that many."""

    def make() -> gym.Env:
        return IdentityEnv(4, ep_length=ep_length) if kind == "discrete" else IdentityEnvBox(ep_length=ep_length)

    return make() if n_envs is None else make_vec_env(make, n_envs=n_envs, seed=1)


def identity_fqi(kind: str, env: gym.Env | None = None, **kwargs: Any) -> FQI:
    """FQI on IdentityEnv(4) (``kind`` discrete) or IdentityEnvBox (box), with ``FQI_HYPERPARAMETERS``, rounds of 40."""
    params: dict[str, Any] = dict(
        FQI_HYPERPARAMETERS,
        train_freq=40,
        batch_size=32,
        buffer_size=500,
        learning_rate=3e-3,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    if kind == "box":
        params["policy_kwargs"] = dict(net_arch=[16], cem_population=16, cem_iterations=2, cem_elite_frac=0.25)
    params.update(kwargs)
    return FQI("MlpPolicy", identity_env(kind, FQI_EP_LENGTH) if env is None else env, **params)


def record_buffer_sizes(monkeypatch: Any) -> list[int]:
    """:return: the size of every replay buffer created from now on (filled as they are)"""
    sizes: list[int] = []
    original = buffers.ReplayBuffer.__init__

    def init(self, buffer_size, *args, **kwargs):
        sizes.append(int(buffer_size))
        original(self, buffer_size, *args, **kwargs)

    monkeypatch.setattr(buffers.ReplayBuffer, "__init__", init)
    return sizes


# ---- the launcher in a subprocess -----------------------------------------------------------------------------------

PYTHON_M = [sys.executable, "-m", "sb3_course"]


def headless_env(**extra: str) -> dict[str, str]:
    """The environment of a launcher subprocess: headless and single-threaded, whatever the developer's shell has."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **extra)
    return env


def run_module(
    *args: str, cwd: Path, env: dict[str, str] | None = None, command: list[str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess:
    """
    Run ``python -m sb3_course ARGS`` (or ``command ARGS``).

    :return: the finished process, stdout and stderr as text
    """
    return subprocess.run(
        [*(command or PYTHON_M), *args],
        cwd=cwd,
        env=headless_env() if env is None else env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def output(proc: subprocess.CompletedProcess, tail: int | None = None) -> str:
    """The stdout and stderr of a process (their last ``tail`` characters), for an assertion message."""
    stdout, stderr = (proc.stdout, proc.stderr) if tail is None else (proc.stdout[-tail:], proc.stderr[-tail:])
    return f"--- stdout\n{stdout}\n--- stderr\n{stderr}"


def vec_env_of(env: VecEnv) -> DummyVecEnv:
    """The base ``DummyVecEnv`` under vec env wrappers."""
    while not isinstance(env, DummyVecEnv):
        env = env.venv  # type: ignore[attr-defined]
    return env


@contextlib.contextmanager
def chdir(folder: Path) -> Iterator[None]:
    """Work in ``folder`` for the block, in-process (``contextlib.chdir`` is Python 3.11's; we support 3.10)."""
    previous = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(previous)
