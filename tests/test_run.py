"""Smoke tests (SB3's test_run.py): every option combination learns a few hundred steps; bad arguments are refused."""

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnvBox
from stable_baselines3.common.logger import configure

from sb3_course import REINFORCE

LOSS_KEYS = ("train/policy_loss", "train/entropy", "train/baseline", "train/grad_norm", "train/grad_var")


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
@pytest.mark.parametrize("reward_to_go", [True, False])
@pytest.mark.parametrize("normalize_advantage", [True, False])
def test_options_cartpole(baseline: str, reward_to_go: bool, normalize_advantage: bool):
    model = REINFORCE(
        "MlpPolicy",
        "CartPole-v1",
        n_episodes=2,
        baseline=baseline,
        reward_to_go=reward_to_go,
        normalize_advantage=normalize_advantage,
        ent_coef=0.01,
        max_grad_norm=0.5,
        value_batch_size=16,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
    )
    model.learn(300)
    assert model.num_timesteps >= 300
    assert model._n_updates >= 1
    logged = model.logger.name_to_value
    for key in LOSS_KEYS:
        assert np.isfinite(logged[key]), key
    assert ("train/value_loss" in logged) == (baseline == "value")
    # no critic is built when it is not used
    assert hasattr(model.policy, "value_net") == (baseline == "value")


def test_box_and_schedules():
    model = REINFORCE(
        "MlpPolicy",
        make_vec_env(lambda: IdentityEnvBox(ep_length=20), n_envs=2),
        learning_rate=lambda progress: 1e-3 * progress,
        vf_learning_rate=lambda progress: 3e-3 * progress,
        n_episodes=2,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[8]), log_std_init=-1.0),
        seed=0,
    )
    model.learn(200)
    assert model.policy.value_optimizer.param_groups[0]["lr"] < 3e-3
    assert model.policy.optimizer.param_groups[0]["lr"] < 1e-3
    assert model.logger.name_to_value["train/learning_rate"] < 1e-3


def test_logged_keys(tmp_path):
    model = REINFORCE("MlpPolicy", "CartPole-v1", n_episodes=1, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    # SB3's time/ and rollout/ keys, and ours, namespaced
    for key in ("time/fps", "time/total_timesteps", "time/iterations", "rollout/ep_rew_mean", *LOSS_KEYS, "train/n_updates"):
        assert key in header, key


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(n_episodes=0), "n_episodes"),
        (dict(n_episodes=2.5), "n_episodes"),
        (dict(gamma=1.5), "gamma"),
        (dict(baseline="average"), "baseline"),
        (dict(baseline_decay=1.0), "baseline_decay"),
        (dict(n_value_epochs=0), "n_value_epochs"),
        (dict(value_batch_size=0), "value_batch_size"),
        (dict(max_grad_norm=-1.0), "max_grad_norm"),
        (dict(learning_rate=-1e-3), "learning_rate"),
        (dict(vf_learning_rate=0.0), "vf_learning_rate"),
        (dict(ent_coef=float("nan")), "ent_coef"),
    ],
)
def test_invalid_hyperparameters(kwargs: dict, name: str):
    with pytest.raises(ValueError, match=name) as error:
        REINFORCE("MlpPolicy", "CartPole-v1", **kwargs)
    # the message names the bad value and what is accepted
    assert "expected" in str(error.value)
    assert repr(next(iter(kwargs.values()))) in str(error.value)
