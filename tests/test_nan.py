"""
NaN / inf checks with our algorithms: without any wrapper, the first non-finite observation, reward, target or loss
stops training with a ``NonFiniteError`` naming what, which env and which step; under SB3's ``VecCheckNan`` (adapted
from SB3's tests/test_vec_check_nan.py) the wrapper raises first. And REINFORCE on an env whose episodes never end
stops after ``max_unfinished_steps``.
"""

import inspect
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.algos import LOSS_KEYS, MODEL_LIST, TABULAR, make_model
from helpers.asserts import assert_finite_parameters
from helpers.callbacks import learn_logged
from helpers.datasets import DISCRETE_3, hand_made_buffer, hand_made_fqi
from helpers.envs import NanAfterEnv, NeverEndingEnv
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

from sb3_course import FQE, FQI, REINFORCE
from sb3_course.common import finite
from sb3_course.common.finite import NonFiniteError

# (algorithm, the action space of the NanAfterEnv)
DEEP_CASES = [
    (REINFORCE, spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)),
    (FQI, spaces.Discrete(2)),
    (FQI, spaces.Box(-1.0, 1.0, shape=(1,))),
]
# FQI: rounds of 20 transitions, two iterations of 5 steps after each
FQI_BUDGET: dict[str, Any] = dict(train_freq=20, gradient_steps=5, batch_size=8)


def case_id(value: Any) -> str:
    return value.__name__ if isinstance(value, type) else str(value)


def nan_model(algo: type[BaseAlgorithm], env: Any, **kwargs: Any) -> Any:
    return make_model(algo, env, **{**(FQI_BUDGET if algo is FQI else {}), **kwargs})


@pytest.mark.parametrize("algo, action_space", DEEP_CASES, ids=case_id)
@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_check_nan_observation(algo, action_space, bad_value):
    env = VecCheckNan(DummyVecEnv([lambda: NanAfterEnv(action_space, bad_step=7, bad_value=bad_value)]), raise_exception=True)
    model = nan_model(algo, env)
    with pytest.raises(ValueError, match=r"nan|inf"):
        model.learn(100 if algo is REINFORCE else 60)
    assert model.num_timesteps == 6  # the 7th step raised before it was counted


# (algorithm, the env, timesteps)
FINITE_INPUT_CASES = [
    *[
        pytest.param(
            algo,
            lambda space=space: DummyVecEnv([lambda: NanAfterEnv(space)]),
            30 if algo is REINFORCE else 60,
            id=f"{algo.__name__}-{space}",
        )
        for algo, space in DEEP_CASES
    ],
    *[pytest.param(algo, lambda: make_vec_env("FrozenLake-v1", n_envs=2, seed=0), 200, id=algo.__name__) for algo in TABULAR],
]


@pytest.mark.parametrize("algo, make_env, n_steps", FINITE_INPUT_CASES)
def test_no_error_on_finite_input(algo, make_env, n_steps):
    """Under VecCheckNan, finite input trains without error (the targets, CEM and the regression stay finite)."""
    env = VecCheckNan(make_env(), raise_exception=True)
    model = nan_model(algo, env)
    model.learn(n_steps)
    assert model.num_timesteps == n_steps
    if algo is FQI:
        assert model._n_iterations == 6
    if algo in TABULAR:
        assert np.isfinite(model.q_values(np.arange(16))).all()
    assert_finite_parameters(model)


def test_reinforce_check_nan_action():
    """A broken policy (NaN weights) is caught by VecCheckNan before its action reaches the env."""
    env = VecCheckNan(DummyVecEnv([NanAfterEnv]), raise_exception=True)
    model = nan_model(REINFORCE, env)
    with th.no_grad():
        model.policy.action_net.bias.fill_(np.nan)
    with pytest.raises(ValueError, match="nan"):
        model.learn(20)
    assert env.venv.envs[0].n_steps == 0


# (algorithm, options, env id)
FINITE_CASES: list[tuple[type[BaseAlgorithm], dict[str, Any], str]] = [
    *[
        (REINFORCE, dict(baseline=baseline, normalize_advantage=True, ent_coef=0.01), env_id)
        for baseline in ("none", "mean", "value")
        for env_id in ("CartPole-v1", "Pendulum-v1")
    ],
    *[(FQI, dict(train_freq=50), env_id) for env_id in ("CartPole-v1", "Pendulum-v1")],
    *[(algo, {}, "FrozenLake-v1") for algo in TABULAR],
]


@pytest.mark.parametrize(
    "algo, options, env_id",
    FINITE_CASES,
    ids=["-".join([algo.__name__, *map(str, options.values()), env_id]) for algo, options, env_id in FINITE_CASES],
)
def test_finite_losses(algo, options, env_id):
    if algo in TABULAR:
        env = make_vec_env(env_id, n_envs=2, seed=0)
    else:
        env = make_vec_env(lambda: gym.make(env_id, max_episode_steps=25), n_envs=2, seed=0)
    model = make_model(algo, env, **options)
    if algo in TABULAR:
        # (the tabular methods dump their logs at the end of every episode: every value dumped)
        logged = learn_logged(model, 100)
        assert len(logged["train/td_error"]) > 0 and np.isfinite(logged["train/td_error"]).all()
    else:
        model.learn(100)
    values = model.logger.name_to_value
    names = list(LOSS_KEYS[algo]) if algo not in TABULAR else []
    if algo is REINFORCE:
        names += ["train/baseline"] + (["train/value_loss"] if options["baseline"] == "value" else [])
    for name in names:
        assert name in values, name
        assert np.isfinite(values[name]), (name, values[name])
    if algo is REINFORCE:
        assert values["train/n_episodes"] >= 2
    assert_finite_parameters(model)


# ---- without VecCheckNan: our own checks ---------------------------------------------------------------------------


class BadRewardAfter(gym.Wrapper):
    """The reward of the ``bad_step``-th step is ``bad_value``."""

    def __init__(self, env: gym.Env, bad_step: int, bad_value: float):
        super().__init__(env)
        self.bad_step, self.bad_value, self.n_steps = bad_step, bad_value, 0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.n_steps += 1
        return obs, self.bad_value if self.n_steps == self.bad_step else reward, terminated, truncated, info


class NanResetEnv(NanAfterEnv):
    """A NaN in the first coordinate of the reset observation."""

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        obs[0] = np.nan
        return obs, info


def raises_non_finite(*parts: str) -> Any:
    """``pytest.raises`` of a ``NonFiniteError`` whose message holds every one of ``parts``."""
    return pytest.raises(NonFiniteError, match="".join(f"(?=.*{re.escape(part)})" for part in parts))


def test_check_helpers():
    assert issubclass(NonFiniteError, ValueError)  # one except catches every bad input
    # the fast test (a sum of squares) overflows: the exact one finds every value finite
    finite.check_array(np.full((2, 3), 1e20, dtype=np.float32), "observation", "num_timesteps=1")
    finite.check_array(np.array([2**62, -(2**62)]), "observation", "num_timesteps=1")  # (integers are skipped)
    obs = {"vector": np.zeros((2, 1)), "image": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -np.inf]])}
    with raises_non_finite("observation['image']: -inf from env 1 (entry 2) at num_timesteps=3;"):
        finite.check_observation(obs, "observation", "num_timesteps=3")


@pytest.mark.parametrize("algo, action_space", DEEP_CASES, ids=case_id)
@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("bad_step", [7, 5], ids=["inside", "final"])
def test_non_finite_observation_stops_training(algo, action_space, bad_value, bad_step):
    """Env 1 of 2 returns a bad observation at its ``bad_step``-th step (step 5 ends an episode: the final one)."""
    envs = [lambda: NanAfterEnv(action_space), lambda: NanAfterEnv(action_space, bad_step=bad_step, bad_value=bad_value)]
    model = nan_model(algo, DummyVecEnv(envs))
    # (REINFORCE: "final observation"; FQI stores it as the "next observation")
    with raises_non_finite("observation", f"{float(bad_value)!r}", "env 1 ", f"num_timesteps={2 * bad_step};"):
        model.learn(10_000)
    assert model.num_timesteps == 2 * bad_step
    assert_finite_parameters(model)
    if algo is FQI:
        assert model._n_iterations == 0  # nothing was fitted on it


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_non_finite_reward_stops_training(algo, bad_value):
    def make_env(bad_step: int) -> Any:
        env = gym.make("FrozenLake-v1") if algo in TABULAR else NanAfterEnv(spaces.Discrete(2))
        return lambda: BadRewardAfter(env, bad_step, bad_value)

    model = nan_model(algo, DummyVecEnv([make_env(10**6), make_env(7)]))
    with raises_non_finite("reward", f"{float(bad_value)!r}", "env 1 ", "num_timesteps=14;"):
        model.learn(10_000)
    assert model.num_timesteps == 14
    if algo in TABULAR:
        # checked before the update: the table is as it was
        assert np.isfinite(model.q_values(np.arange(16))).all()
    else:
        assert_finite_parameters(model)


@pytest.mark.parametrize("algo", [REINFORCE, FQI])
def test_non_finite_reset_observation(algo):
    env = DummyVecEnv([lambda: NanResetEnv(spaces.Discrete(2))])
    model = nan_model(algo, env)
    with raises_non_finite("reset observation: nan", "env 0 (entry 0)", "num_timesteps=0;"):
        model.learn(100)
    assert env.envs[0].n_steps == 0  # never stepped


@pytest.mark.parametrize("algo", TABULAR)
@pytest.mark.filterwarnings("ignore:invalid value encountered")  # (Expected SARSA: 0 * inf, before the check)
def test_non_finite_q_table_entry(algo):
    model = make_model(algo, make_vec_env("FrozenLake-v1", n_envs=2, seed=0))
    model.learn(0)
    model._q[0] = np.nan  # the start state: the first update reads Q(0, a) in both envs
    with raises_non_finite("Q-table entry Q(s, a): nan", "from Q(s=0, a=", ") of env 0 ", "num_timesteps=2;"):
        model.learn(10_000, reset_num_timesteps=False)

    model = make_model(algo, make_vec_env("FrozenLake-v1", n_envs=2, seed=0))
    model.learn(0)
    model._q[1:] = np.inf  # every state but the start one: B(s') is inf once an env leaves it
    before = model._q.copy()
    with raises_non_finite("Q-table entry Q(s', .): inf", "Q(s'=", "num_timesteps="):
        model.learn(10_000, reset_num_timesteps=False)
    np.testing.assert_array_equal(model._q[1:], before[1:])


def test_non_finite_dataset_offline_fqi_and_fqe():
    buffer = hand_made_buffer(DISCRETE_3)
    buffer.rewards[3, 0] = np.nan
    with raises_non_finite("reward: nan from transition 3 of the dataset", "loading"):
        hand_made_fqi(DISCRETE_3, dataset=buffer)
    buffer = hand_made_buffer(DISCRETE_3)
    buffer.next_observations[2, 0, 1] = np.inf
    with raises_non_finite("next observation: inf from transition 2 of the dataset (entry 1)"):
        hand_made_fqi(DISCRETE_3, dataset=buffer)
    with raises_non_finite("next observation: inf from transition 2 of the dataset (entry 1)"):
        FQE(hand_made_fqi(DISCRETE_3), buffer, n_iterations=1, gradient_steps=1)


def fill_nan(module: th.nn.Module) -> None:
    with th.no_grad():
        for param in module.parameters():
            param.fill_(np.nan)


@pytest.mark.parametrize("kind", ["target", "loss"])
def test_non_finite_target_and_loss_fqi(kind, monkeypatch):
    model = hand_made_fqi(DISCRETE_3)
    model.learn(3)  # one iteration
    fill_nan(model.policy)
    if kind == "loss":  # finite targets, a NaN Q-network
        monkeypatch.setattr(model, "compute_targets", lambda data: th.zeros(len(data)))
    message = "target: nan from transition 0" if kind == "target" else "loss: nan"
    with raises_non_finite(message, "iteration 1, num_timesteps=3"):
        model.learn(3, reset_num_timesteps=False)


@pytest.mark.parametrize("kind", ["target", "loss"])
def test_non_finite_target_and_loss_fqe(kind, monkeypatch):
    fqe = FQE(hand_made_fqi(DISCRETE_3), hand_made_buffer(DISCRETE_3), n_iterations=2, gradient_steps=2, seed=0)
    fill_nan(fqe.q_net)
    if kind == "loss":
        monkeypatch.setattr(fqe, "compute_targets", lambda policy: th.zeros(len(fqe.data)))
    message = "target: nan from transition 0" if kind == "target" else "loss: nan"
    with raises_non_finite(message, "FQE iteration 0"):
        fqe.fit()


def test_non_finite_advantage_and_loss_reinforce(monkeypatch):
    model = make_model(REINFORCE, baseline="value")
    fill_nan(model.policy.value_net)  # the critic: V(s_t), the baseline of every step
    with raises_non_finite("advantage (return - baseline): nan", "env 0 (step 0 of an episode)", "num_timesteps="):
        model.learn(1000)
    assert model._n_updates == 0

    model = make_model(REINFORCE, baseline="none")
    evaluate_actions = model.policy.evaluate_actions

    def nan_log_prob(obs: Any, actions: Any) -> Any:
        log_prob, entropy = evaluate_actions(obs, actions)
        return log_prob * np.nan, entropy

    monkeypatch.setattr(model.policy, "evaluate_actions", nan_log_prob)
    with raises_non_finite("loss: nan", "num_timesteps="):
        model.learn(1000)
    assert_finite_parameters(model)  # raised before the gradient step


def test_checks_off_train_on_silently(monkeypatch):
    """The switch of benchmarks/finite_overhead.py: without the checks (nor VecCheckNan), FQI fits NaN silently."""
    monkeypatch.setattr(finite, "ENABLED", False)
    model = nan_model(FQI, DummyVecEnv([lambda: NanAfterEnv(spaces.Discrete(2), bad_step=7)]))
    model.learn(60)
    assert model._n_iterations == 6
    assert not all(th.isfinite(param).all() for param in model.policy.parameters())


# ---- episodes that never end -----------------------------------------------------------------------------------------


class StopAfter(BaseCallback):
    """Fails the test if training gets past ``n_steps`` (it would hang)."""

    def __init__(self, n_steps: int):
        super().__init__()
        self.n_steps = n_steps

    def _on_step(self) -> bool:
        assert self.num_timesteps <= self.n_steps, "REINFORCE went on past max_unfinished_steps"
        return True


def test_never_ending_episode_stops_reinforce(tmp_path):
    model = make_model(REINFORCE, DummyVecEnv([NeverEndingEnv, NeverEndingEnv]), max_unfinished_steps=50)
    with pytest.raises(ValueError, match=r"env 0 has run 50 steps without ending \(max_unfinished_steps=50\).*TimeLimit"):
        model.learn(10**9, callback=StopAfter(1000))
    assert model.num_timesteps == 100  # 50 steps of 2 envs
    model.save(tmp_path / "model.zip")
    assert REINFORCE.load(tmp_path / "model.zip").max_unfinished_steps == 50


def test_never_ending_episode_across_rollouts():
    """Env 0 ends episodes (updates go on), env 1 never does: its episode is carried over until it reaches the bound."""
    envs = [lambda: gym.wrappers.TimeLimit(NeverEndingEnv(), max_episode_steps=5), NeverEndingEnv]
    model = make_model(REINFORCE, DummyVecEnv(envs), max_unfinished_steps=40)
    with pytest.raises(ValueError, match=r"env 1 has run 40 steps without ending.*max_episode_steps"):
        model.learn(10**9, callback=StopAfter(1000))
    assert model._n_updates == 3  # 2 episodes per update: 10 steps of env 0 each, 40 steps in all
    assert model.num_timesteps == 80


def test_max_unfinished_steps_default_and_bad_values():
    assert inspect.signature(REINFORCE).parameters["max_unfinished_steps"].default == 100_000
    for bad in (0, -1, 2.5, "10", True, None):
        with pytest.raises(ValueError, match=re.escape(f"Invalid max_unfinished_steps={bad!r}: expected an integer >= 1")):
            make_model(REINFORCE, max_unfinished_steps=bad)
