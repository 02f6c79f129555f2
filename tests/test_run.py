"""
Smoke tests (SB3's tests/test_run.py): every option of each algorithm learns a few hundred steps with finite losses
and the logged keys; invalid hyperparameters are refused with a message that names the value and what is accepted.
"""

import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers.algos import MODEL_LIST, TABULAR, TINY, make_model, tabular_model
from helpers.callbacks import CaptureWriter, Recorder, learn_logged
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnvBox
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.utils import LinearSchedule

from sb3_course import FQI, REINFORCE
from sb3_course.fqi.policies import CEMQPolicy, FQIPolicy

REINFORCE_LOSS_KEYS = ("train/policy_loss", "train/entropy", "train/baseline", "train/grad_norm")
FQI_ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=50),
}
FQI_LOG_KEYS = ("train/loss", "train/q_mean", "train/target_mean", "train/n_iterations", "rollout/exploration_rate")
TABULAR_ENV_IDS = ["FrozenLake-v1", "CliffWalking-v1", "Taxi-v4", "GridWorld-v0", "FrozenLake8x8-v1"]


def fqi_kwargs(**kwargs: Any) -> dict[str, Any]:
    return {**TINY[FQI], **kwargs}


def assert_logs(logged: dict[str, list[Any]]) -> None:
    for key in FQI_LOG_KEYS:
        assert key in logged, key
        assert all(np.isfinite(value) for value in logged[key]), key


# ---- every algorithm ------------------------------------------------------------------------------------------------

# the keys of the progress file: SB3's time/ and rollout/ keys, and ours, namespaced
LOGGED_KEYS: dict[type[BaseAlgorithm], tuple[str, ...]] = {
    REINFORCE: ("time/fps", "time/total_timesteps", "time/iterations", "rollout/ep_rew_mean", *REINFORCE_LOSS_KEYS),
    FQI: ("time/fps", "time/total_timesteps", "time/episodes", "rollout/ep_rew_mean", "train/learning_rate", *FQI_LOG_KEYS),
    **{
        algo: (
            "time/fps",
            "time/total_timesteps",
            "time/episodes",
            "rollout/ep_rew_mean",
            "rollout/exploration_rate",
            "train/learning_rate",
            "train/td_error",
        )
        for algo in TABULAR
    },
}


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_logged_keys(tmp_path, algo):
    kwargs = dict(n_episodes=1, policy_kwargs=dict(net_arch=[8])) if algo is REINFORCE else {}
    model = make_model(algo, **kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in (*LOGGED_KEYS[algo], "train/n_updates"):
        assert key in header, key


REINFORCE_INVALID: list[tuple[dict[str, Any], str]] = [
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
]
FQI_INVALID: list[tuple[dict[str, Any], str]] = [
    (dict(n_iterations=0), "n_iterations"),
    (dict(n_iterations=1.5), "n_iterations"),
    (dict(gradient_steps=0), "gradient_steps"),
    (dict(gradient_steps=-1), "gradient_steps"),
    (dict(batch_size=0), "batch_size"),
    (dict(loss="l1"), "loss"),
    (dict(gamma=2.0), "gamma"),
    (dict(gamma=-0.1), "gamma"),
    (dict(max_grad_norm=0.0), "max_grad_norm"),
    (dict(target_batch_size=0), "target_batch_size"),
    (dict(collection_policy="greedy"), "collection_policy"),
    (dict(collection_policy=3), "collection_policy"),
    (dict(exploration_fraction=2.0), "exploration_fraction"),
    (dict(exploration_initial_eps=-0.5), "exploration_initial_eps"),
    (dict(exploration_final_eps=1.5), "exploration_final_eps"),
    (dict(learning_rate=-1e-3), "learning_rate"),
]
# CEM's parameters, of the policy of Box actions
FQI_INVALID_CEM: list[tuple[dict[str, Any], str]] = [
    (dict(cem_population=1), "cem_population"),
    (dict(cem_iterations=0), "cem_iterations"),
    (dict(cem_elite_frac=0.0), "cem_elite_frac"),
    (dict(cem_elite_frac=1.5), "cem_elite_frac"),
    (dict(cem_initial_std=0.0), "cem_initial_std"),
]
TABULAR_INVALID = [
    ("gamma", 1.5, r"a float in \[0, 1\]"),
    ("exploration_fraction", -0.1, r"a float in \[0, 1\]"),
    ("exploration_initial_eps", 2.0, r"a probability in \[0, 1\]"),
    ("exploration_final_eps", -0.5, r"a probability in \[0, 1\]"),
    ("learning_rate", 0.0, "a finite float > 0 or a schedule"),
]
# (algorithm, env, keyword arguments, the bad value's name, its value, what is accepted)
INVALID_CASES: list[tuple[type[BaseAlgorithm], str, dict[str, Any], str, Any, str]] = [
    *[(REINFORCE, "CartPole-v1", kwargs, name, kwargs[name], "") for kwargs, name in REINFORCE_INVALID],
    *[(FQI, "CartPole-v1", kwargs, name, kwargs[name], "") for kwargs, name in FQI_INVALID],
    *[
        (FQI, "Pendulum-v1", dict(policy_kwargs=dict(net_arch=[16], **kwargs)), name, kwargs[name], "")
        for kwargs, name in FQI_INVALID_CEM
    ],
    *[
        (algo, "FrozenLake-v1", {name: value}, name, value, accepted)
        for algo in TABULAR
        for name, value, accepted in TABULAR_INVALID
    ],
]


@pytest.mark.parametrize(
    "algo, env_id, kwargs, name, value, accepted",
    INVALID_CASES,
    ids=[f"{case[0].__name__}-{case[3]}={case[4]!r}" for case in INVALID_CASES],
)
def test_invalid_hyperparameters(algo, env_id, kwargs, name, value, accepted):
    """The message names the bad value and what is accepted."""
    env = make_vec_env(env_id, n_envs=1, seed=0) if algo in TABULAR else gym.make(env_id)
    with pytest.raises(ValueError, match=rf"Invalid {name}={re.escape(repr(value))}: expected {accepted}"):
        make_model(algo, env, **kwargs)


# ---- REINFORCE ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
@pytest.mark.parametrize("reward_to_go", [True, False])
@pytest.mark.parametrize("normalize_advantage", [True, False])
def test_reinforce_options(baseline: str, reward_to_go: bool, normalize_advantage: bool):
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
    for key in REINFORCE_LOSS_KEYS:
        assert np.isfinite(logged[key]), key
    assert ("train/value_loss" in logged) == (baseline == "value")
    # no critic is built when it is not used
    assert hasattr(model.policy, "value_net") == (baseline == "value")


def test_reinforce_box_and_schedules():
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


# ---- FQI ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(FQI_ENVS))
@pytest.mark.parametrize("loss", ["huber", "mse"])
@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("reset_each_iteration", [False, True])
def test_fqi_options(kind, loss, double_q, reset_each_iteration):
    n_envs = 2 if double_q else 1
    model = FQI(
        "MlpPolicy",
        make_vec_env(FQI_ENVS[kind], n_envs=n_envs, seed=0),
        **fqi_kwargs(loss=loss, double_q=double_q, reset_each_iteration=reset_each_iteration, learning_starts=50),
    )
    assert isinstance(model.policy, FQIPolicy if kind == "discrete" else CEMQPolicy)
    logged = learn_logged(model, 300)
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() * n_envs == 300
    # 3 collection rounds of N=100 transitions, K=2 iterations of S=10 steps after each
    assert model._n_iterations == 3 * 2
    assert model._n_updates == 3 * 2 * 10
    assert_logs(logged)
    assert logged["train/n_iterations"][-1] == 6
    for param in model.policy.parameters():
        assert th.isfinite(param).all()


def test_fqi_her_replay_buffer_is_used_or_refused():
    """
    The docstring offers replay_buffer_class=HerReplayBuffer, but HER relabels goals only in its sample(), which FQI
    never calls (it regresses on the raw arrays): either refuse it with a ValueError naming replay_buffer_class, or
    regress on the relabelled transitions too.
    """
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.envs import BitFlippingEnv

    kwargs = fqi_kwargs(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4), train_freq=40)
    try:
        model = FQI("MultiInputPolicy", BitFlippingEnv(n_bits=4), **kwargs)
    except ValueError as error:
        assert "replay_buffer_class" in str(error)
        return
    model.learn(40)
    assert len(model.transitions()) > 40, "FQI fitted the 40 collected transitions only: HER relabelled nothing"


# ---- the tabular methods --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", TABULAR)
@pytest.mark.parametrize("env_id", TABULAR_ENV_IDS)
def test_tabular_envs(algo, env_id):
    model = tabular_model(algo, env_id, n_envs=2, policy_kwargs=dict(initial_q=1.0))
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(600, log_interval=1)
    assert model.num_timesteps == 600 and model._n_updates == 300
    q = model.q_values(np.arange(model.observation_space.n))
    assert q.shape == (model.observation_space.n, model.action_space.n) and np.isfinite(q).all()
    assert np.any(q != 1.0), "nothing was learned"
    if model._episode_num > 0:
        # one dump every log_interval=1 episode
        assert len(writer.dumps) == model._episode_num
        for dump in writer.dumps:
            for key in ("train/learning_rate", "rollout/exploration_rate", "time/fps", "time/episodes", "rollout/ep_rew_mean"):
                assert key in dump and np.isfinite(dump[key]), key
        # (two episodes that end at the same step: the second dump has no new TD errors)
        td_errors = [dump["train/td_error"] for dump in writer.dumps if "train/td_error" in dump]
        assert len(td_errors) > 0 and np.all(np.isfinite(td_errors)) and max(td_errors) > 0
        assert writer.dumps[-1]["rollout/exploration_rate"] == pytest.approx(model.exploration_rate)
        assert writer.dumps[-1]["train/learning_rate"] == pytest.approx(0.2)


@pytest.mark.parametrize("algo", TABULAR)
def test_tabular_schedules(algo: type[BaseAlgorithm]) -> None:
    # learning-rate schedule of the progress remaining, linear epsilon from 1 to 0.1 over the first half
    model = tabular_model(algo, n_envs=4, learning_rate=LinearSchedule(0.5, 0.1, 1.0), exploration_final_eps=0.1)
    recorder = Recorder("states")
    alphas, epsilons = [], []

    class Schedules(BaseCallback):
        model: Any

        def _on_step(self) -> bool:
            alphas.append(self.model._alpha)
            epsilons.append(self.model.exploration_rate)
            return True

    model.learn(4000, callback=[recorder, Schedules()])
    progress = 1.0 - np.arange(0, 4000, 4) / 4000
    np.testing.assert_allclose(alphas, 0.5 - 0.4 * (1 - progress))
    np.testing.assert_allclose(epsilons, np.where(1 - progress > 0.5, 0.1, 1.0 - 0.9 * (1 - progress) / 0.5))
    # exploration_fraction=0: epsilon is the final value from the start
    constant = tabular_model(algo, exploration_fraction=0.0, exploration_initial_eps=1.0, exploration_final_eps=0.1)
    constant.learn(10)
    assert constant.exploration_rate == 0.1
