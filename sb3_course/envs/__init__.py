"""
Environments of the lectures, registered with gymnasium when ``sb3_course`` is imported.

Processes that do not import ``sb3_course`` (a ``SubprocVecEnv`` worker started with ``spawn``, a script that only
imports gymnasium) can use the ``"module:EnvId"`` form: ``gym.make("sb3_course:GridWorld-v0")``.
"""

import gymnasium as gym

from sb3_course.envs.grid_world import GridWorldEnv

__all__ = ["GridWorldEnv", "register_envs"]


def register_envs() -> None:
    """Register ``GridWorld-v0`` with gymnasium (idempotent)."""
    if "GridWorld-v0" not in gym.registry:
        gym.register(id="GridWorld-v0", entry_point="sb3_course.envs.grid_world:GridWorldEnv", max_episode_steps=100)


register_envs()
