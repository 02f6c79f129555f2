"""
An FQI whose hyperparameters are all away from their defaults, on the identity envs (save / load, datasets,
collection models), and a record of the replay buffer sizes.
"""

from typing import Any

import gymnasium as gym
from stable_baselines3.common import buffers
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox
from stable_baselines3.common.type_aliases import GymEnv

from sb3_course import FQI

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
