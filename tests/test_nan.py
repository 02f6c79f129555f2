"""NaN / inf checks with our algorithms, adapted from SB3's tests/test_vec_check_nan.py."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import LOSS_KEYS, TABULAR, NanAfterEnv, assert_finite_parameters, learn_logged, make_model
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

from sb3_course import FQI, REINFORCE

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
        names += ["train/baseline", "train/grad_var"] + (["train/value_loss"] if options["baseline"] == "value" else [])
    for name in names:
        assert name in values, name
        assert np.isfinite(values[name]), (name, values[name])
    if algo is REINFORCE:
        assert values["train/n_episodes"] >= 2
    assert_finite_parameters(model)
