"""
Our algorithms, as the generic tests see them: the table of the algorithms they are parametrized over (as SB3's
tests/ ``MODEL_LIST``), their launcher names, tiny hyperparameters, default envs and logged keys, and the models
built from them.
"""

import copy
from typing import Any

from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.type_aliases import GymEnv

from sb3_course import FQI, REINFORCE, SARSA, ExpectedSARSA, QLearning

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
