"""
The dataset ``{(s_i, a_i, r_i, s'_i)}`` of the fitted methods (FQI, FQE): the replay buffer as flat arrays, the
sampler that draws the regressions' minibatches from it (see docs/algorithms/fqi.md), and the checks that stop a fit
at the first NaN / inf of its data, targets or loss (:mod:`sb3_course.common.finite`).
"""

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_course.common import finite
from sb3_course.common.obs import Observation, map_obs, row_bytes, take

# minibatches are gathered in blocks of about this many bytes of observations
BLOCK_BYTES = 64 * 2**20


@dataclass
class Transitions:
    """The whole dataset ``{(s_i, a_i, r_i, s'_i)}``, flattened over envs (numpy views of the replay buffer)."""

    observations: Observation
    actions: np.ndarray
    next_observations: Observation
    rewards: np.ndarray
    terminated: np.ndarray

    def __len__(self) -> int:
        return len(self.rewards)

    @classmethod
    def from_replay_buffer(cls, buffer: ReplayBuffer, vec_normalize_env: VecNormalize | None = None) -> "Transitions":
        """
        :param buffer: the dataset, in a replay buffer of shape (steps, n_envs, ...)
        :param vec_normalize_env: normalizes the rewards, when the env is wrapped in one
        :return: its transitions as flat views in the order they were added, (step, env) by (step, env) (no copy)
        """
        size = buffer.size()

        def flat(array: np.ndarray) -> np.ndarray:
            return array[:size].reshape(size * buffer.n_envs, *array.shape[2:])

        rewards = flat(buffer.rewards)
        if vec_normalize_env is not None:
            rewards = vec_normalize_env.normalize_reward(rewards)
        return cls(
            observations=map_obs(flat, buffer.observations),
            actions=flat(buffer.actions),
            next_observations=map_obs(flat, buffer.next_observations),
            rewards=rewards,
            # truncation is not termination: dones * (1 - timeouts) (SB3 #284)
            terminated=flat(buffer.dones) * (1.0 - flat(buffer.timeouts)),
        )

    def check_finite(self) -> None:
        """:raises NonFiniteError: at the first NaN / inf of the dataset, naming the index of its transition"""
        hint = "clean the dataset (e.g. drop those transitions) before fitting on it"
        for name in ("observations", "actions", "rewards", "next_observations"):
            what = name.removesuffix("s").replace("_", " ")
            finite.check_observation(getattr(self, name), what, "loading", finite.transition, hint)


def check_last_added(buffer: ReplayBuffer, num_timesteps: int) -> None:
    """
    :param buffer: a replay buffer the transitions of a ``VecEnv`` step were just added to (one per env)
    :param num_timesteps: the model's ``num_timesteps``, this step counted
    :raises NonFiniteError: at the first NaN / inf of their observations, next observations (the final ones where
        an episode ended) and rewards, before anything is fitted on them
    """
    row = (buffer.pos - 1) % buffer.buffer_size
    when = f"num_timesteps={num_timesteps}"
    finite.check_observation(map_obs(lambda array: array[row], buffer.observations), "observation", when)
    finite.check_observation(map_obs(lambda array: array[row], buffer.next_observations), "next observation", when)
    finite.check_array(buffer.rewards[row], "reward", when)


def check_targets(targets: th.Tensor, when: str) -> float:
    """
    :param targets: the frozen targets of the whole dataset
    :param when: which iteration
    :return: their mean (for the logs): finite if and only if every target is (or their sum overflows)
    :raises NonFiniteError: at the first NaN / inf target, naming its transition
    """
    mean = targets.mean().item()
    if not np.isfinite(mean):
        hint = "the Q-network diverged (a lower learning_rate or smaller rewards may help)"
        finite.check_tensor(targets, "target", when, finite.transition, hint)
    return mean


def check_loss(loss: float, when: str) -> None:
    """:raises NonFiniteError: if the regression's ``loss`` (already on the CPU) is NaN or inf"""
    finite.check_value(loss, "loss", when, "the regression diverged (a lower learning_rate may help)")


def sample_minibatches(
    data: Transitions,
    targets: th.Tensor,
    batch_size: int,
    gradient_steps: int,
    to_tensor: Callable[[Observation], th.Tensor | dict[str, th.Tensor]],
) -> Iterator[tuple[th.Tensor | dict[str, th.Tensor], th.Tensor, th.Tensor]]:
    """
    The regression's sampler: ``gradient_steps`` minibatches of ``batch_size`` transitions and their targets, drawn
    uniformly with replacement. They are drawn, gathered and moved to the device in blocks of many steps (about
    ``BLOCK_BYTES`` of observations: one ``randint``, one gather, one tensor conversion per block) rather than one
    step at a time: the same indices as one ``randint`` per step, without the per-step cost.

    :param data: the dataset
    :param targets: the frozen targets ``y_i`` of the whole dataset, on the model's device
    :param batch_size: transitions per minibatch
    :param gradient_steps: number of minibatches
    :param to_tensor: observations (numpy) -> tensors on the model's device, normalized as the model sees them
    :return: ``(observations, actions, targets)`` of each minibatch, as tensors
    """
    steps_per_block = max(1, BLOCK_BYTES // max(1, row_bytes(data.observations) * batch_size))
    for first in range(0, gradient_steps, steps_per_block):
        n_steps = min(steps_per_block, gradient_steps - first)
        indices = np.random.randint(0, len(data), size=n_steps * batch_size)
        obs = to_tensor(take(data.observations, indices))
        actions = th.as_tensor(data.actions[indices], device=targets.device)
        block_targets = targets[th.as_tensor(indices, device=targets.device)]
        for step in range(n_steps):
            rows = slice(step * batch_size, (step + 1) * batch_size)
            yield take(obs, rows), actions[rows], block_targets[rows]
