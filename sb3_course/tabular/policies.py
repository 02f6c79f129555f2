"""The policy of the tabular methods: a Q-table."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_course.common.checks import require_float
from sb3_course.common.spaces import UnsupportedSpaceError


class TabularPolicy(BasePolicy):
    """
    A table ``Q(s, a)`` for ``Discrete`` observations and actions, acting greedily: ``pi(s) = argmax_a Q(s, a)``
    (the first best action on ties). Exploration (epsilon-greedy) belongs to the algorithm, as in SB3's DQN.

    The greedy action stays deterministic, ties included: SB3's ``predict(deterministic=True)`` must be reproducible,
    and any maximiser of ``Q*`` is optimal. While learning, and in ``predict(deterministic=False)``, the algorithm
    breaks greedy ties at random instead (an all-zero table would otherwise take action 0 everywhere).

    The table is ``q_table``, a float64 ``nn.Parameter`` of shape ``(n_states, n_actions)`` without gradient
    (the TD updates are written in closed form): it is in the policy's ``state_dict``, so SB3's ``save`` / ``load``,
    ``get_parameters`` / ``set_parameters`` and ``policy.save`` / ``TabularPolicy.load`` carry it as a plain tensor
    (``policy.pth`` loads with ``torch.load(..., weights_only=True)``). On the CPU, :meth:`numpy_table` is a numpy
    view of the same memory, which the algorithms update in place at every step.

    :param observation_space: ``Discrete`` observation space (``start`` other than 0 allowed)
    :param action_space: ``Discrete`` action space (``start`` other than 0 allowed)
    :param lr_schedule: Not used: there is no optimizer (kept for SB3's policy signature)
    :param initial_q: Initial value of every entry (optimistic initialisation when above the returns)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule | None = None,
        initial_q: float = 0.0,
    ):
        for kind, space in (("observation", observation_space), ("action", action_space)):
            if not isinstance(space, spaces.Discrete):
                raise UnsupportedSpaceError(f"TabularPolicy does not support the {kind} space {space}; supported: Discrete")
        require_float(dict(initial_q=initial_q), "initial_q")
        super().__init__(observation_space, action_space)
        self.initial_q = float(initial_q)
        self.n_states = int(observation_space.n)  # type: ignore[attr-defined]
        self.n_actions = int(action_space.n)  # type: ignore[attr-defined]
        self.observation_start = int(observation_space.start)  # type: ignore[attr-defined]
        self.action_start = int(action_space.start)  # type: ignore[attr-defined]
        table = th.full((self.n_states, self.n_actions), self.initial_q, dtype=th.float64)
        self.q_table = nn.Parameter(table, requires_grad=False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        # (not BaseModel's: no features extractor, hence no normalize_images)
        return dict(
            observation_space=self.observation_space,
            action_space=self.action_space,
            lr_schedule=self._dummy_schedule,
            initial_q=self.initial_q,
        )

    def numpy_table(self) -> np.ndarray:
        """
        :return: the Q-table as a numpy array; on the CPU a view of ``q_table`` (writes go to the parameter)
        """
        table = self.q_table.detach()
        if table.device.type == "cpu":
            return table.numpy()
        return table.cpu().numpy()

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of observations (integer tensor)
        :return: ``Q(s, .)``, shape ``(batch, n_actions)``
        """
        assert isinstance(obs, th.Tensor)
        return self.q_table[obs.long().reshape(-1) - self.observation_start]

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # always greedy: epsilon-greedy exploration is the algorithm's (see TabularAlgorithm.predict)
        return self.q_values(observation).argmax(dim=1) + self.action_start
