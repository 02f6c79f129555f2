"""
REINFORCE's run-time checks: an env whose episodes never end (REINFORCE would step it forever, its memory growing),
and the first NaN / inf in the targets of an update.
"""

import numpy as np

from sb3_course.common import finite
from sb3_course.common.episodes import Episode, EpisodeBuffer


def check_unfinished(episode_buffer: EpisodeBuffer, max_unfinished_steps: int) -> None:
    """
    REINFORCE learns from finished episodes only: an env whose episode never ends would be stepped forever.

    :raises ValueError: when an env's episode has run ``max_unfinished_steps`` steps without ending
    """
    env_idx, n_steps = episode_buffer.longest_running()
    if n_steps >= max_unfinished_steps:
        raise ValueError(
            f"The episode of env {env_idx} has run {n_steps} steps without ending (max_unfinished_steps="
            f"{max_unfinished_steps}): REINFORCE learns from finished episodes only. Give the env a time limit: "
            "gymnasium.wrappers.TimeLimit(env, max_episode_steps=...), or gym.make(env_id, max_episode_steps=...)"
        )


def check_targets(
    advantages: np.ndarray, value_targets: np.ndarray, episodes: list[Episode], lengths: np.ndarray, num_timesteps: int
) -> None:
    """:raises NonFiniteError: at the first NaN / inf advantage or critic target of the batch, naming its env"""
    hint = "the returns or the critic diverged"

    def locate(row: int) -> str:
        episode = int(np.searchsorted(np.cumsum(lengths), row, side="right"))
        return f"env {episodes[episode].env_index} (step {row - int(np.sum(lengths[:episode]))} of an episode)"

    finite.check_array(advantages, "advantage (return - baseline)", f"num_timesteps={num_timesteps}", locate, hint)
    finite.check_array(value_targets, "value target (reward-to-go)", f"num_timesteps={num_timesteps}", locate, hint)
