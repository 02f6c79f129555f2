"""REINFORCE's ``log_grad_var``: ``train/grad_var`` only when asked for, and nothing else changes with it."""

from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import REINFORCE


def learned(log_grad_var: bool | None) -> REINFORCE:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    kwargs: dict[str, Any] = {} if log_grad_var is None else {"log_grad_var": log_grad_var}
    model = REINFORCE("MlpPolicy", env, n_episodes=4, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu", **kwargs)
    return model.learn(400)


def test_grad_var_off_by_default() -> None:
    model = learned(None)
    assert model.log_grad_var is False
    assert "train/grad_var" not in model.logger.name_to_value


def test_grad_var_logged_when_asked_and_changes_nothing_else() -> None:
    with_var, without = learned(True), learned(False)
    grad_var = with_var.logger.name_to_value["train/grad_var"]
    assert np.isfinite(grad_var) and grad_var > 0
    logged = {key: value for key, value in with_var.logger.name_to_value.items() if key != "train/grad_var"}
    assert logged == dict(without.logger.name_to_value)
    for (name, a), (_, b) in zip(with_var.policy.state_dict().items(), without.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name


def test_grad_var_must_be_a_bool() -> None:
    with pytest.raises((TypeError, ValueError), match="log_grad_var"):
        REINFORCE("MlpPolicy", "CartPole-v1", log_grad_var="yes", device="cpu")  # type: ignore[arg-type]
