"""
Identity learning (SB3's tests/test_identity.py): each algorithm learns to repeat the observation, to 90% of the
maximum reward (episodes of 100 steps, reward 1 per correct step: the maximum is 100); an untrained model does not.
"""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import pytest
from helpers.algos import MODEL_LIST, TABULAR, make_model
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox, IdentityEnvMultiBinary, IdentityEnvMultiDiscrete
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_course import FQI, REINFORCE

# REINFORCE: env, learning steps, learning rate
REINFORCE_SPACES: dict[str, tuple[Callable[[], gym.Env], int, float]] = {
    "Discrete": (lambda: IdentityEnv(4), 12_000, 1e-2),
    "MultiDiscrete": (lambda: IdentityEnvMultiDiscrete(2), 20_000, 1e-2),
    "MultiBinary": (lambda: IdentityEnvMultiBinary(2), 12_000, 1e-2),
    "Box": (lambda: IdentityEnvBox(eps=0.5), 20_000, 3e-3),
}
FQI_DISCRETE = dict(gamma=0.5, learning_rate=1e-2, exploration_fraction=0.5, policy_kwargs=dict(net_arch=[32]))
# the critic and CEM's argmax together: reward 1 when |a - s| <= 0.1
FQI_BOX = dict(
    gamma=0.0,
    learning_rate=1e-2,
    n_iterations=1,
    gradient_steps=20,
    exploration_fraction=0.5,
    policy_kwargs=dict(net_arch=[32]),
)
TABULAR_KWARGS = dict(learning_rate=0.5, gamma=0.5, exploration_fraction=0.5)


def reinforce_case(space: str, baseline: str) -> Any:
    make_env, n_steps, learning_rate = REINFORCE_SPACES[space]
    kwargs = dict(
        learning_rate=learning_rate,
        n_episodes=4,
        gamma=0.9,
        baseline=baseline,
        normalize_advantage=True,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
        device="cpu",
    )
    # trained on 2 envs, evaluated on another, seeded otherwise
    return pytest.param(
        REINFORCE,
        lambda: make_vec_env(make_env, n_envs=2, seed=0),
        kwargs,
        n_steps,
        lambda: make_vec_env(make_env, n_envs=1, seed=1),
        id=f"REINFORCE-{space}-{baseline}",
    )


def discrete() -> GymEnv:
    return IdentityEnv(4)


def box() -> GymEnv:
    return IdentityEnvBox(eps=0.1)


# (algorithm, training env, hyperparameters, learning steps, evaluation env)
IDENTITY_CASES = [
    *[reinforce_case(space, baseline) for space in REINFORCE_SPACES for baseline in ("mean", "value")],
    *[pytest.param(FQI, discrete, dict(FQI_DISCRETE, seed=seed), 500, discrete, id=f"FQI-Discrete-{seed}") for seed in (0, 1)],
    *[pytest.param(FQI, box, dict(FQI_BOX, seed=seed), 1000, box, id=f"FQI-Box-{seed}") for seed in (0, 1)],
    *[
        pytest.param(algo, discrete, dict(TABULAR_KWARGS, seed=seed), 1000, discrete, id=f"{algo.__name__}-{seed}")
        for algo in TABULAR
        for seed in (0, 1)
    ],
]


@pytest.mark.parametrize("algo, make_env, kwargs, n_steps, make_eval_env", IDENTITY_CASES)
def test_identity(algo, make_env, kwargs, n_steps, make_eval_env):
    model = make_model(algo, make_env(), **kwargs)
    model.learn(n_steps)
    # raises AssertionError below 90% of the maximum reward
    evaluate_policy(model, make_eval_env(), n_eval_episodes=5, reward_threshold=90, warn=False)


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_identity_untrained_fails(algo: type[BaseAlgorithm]):
    """The threshold can fail: an untrained model does not reach it."""
    model = make_model(algo, IdentityEnv(4))
    with pytest.raises(AssertionError):
        evaluate_policy(model, IdentityEnv(4), n_eval_episodes=5, reward_threshold=90)
