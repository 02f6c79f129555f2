"""The map of a model's values on its grid env, logged during training: a training run to watch, not a table to read."""

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image

from sb3_course.common.checks import require_int
from sb3_course.common.value_estimates import ValueEstimate, value_estimate
from sb3_course.planning.grid import GridLayout
from sb3_course.planning.plots import figure_array, plot_values
from sb3_course.wrappers import OneHotObservation

__all__ = ["ValueMapCallback", "grid_observations", "model_values"]


def grid_observations(space: spaces.Space, layout: GridLayout) -> np.ndarray:
    """
    The observation of every cell of a grid, as the model sees it.

    :param space: the model's observation space: ``Discrete(n_states)``, or ``Box((n_states,))`` read as one-hot
        (:class:`~sb3_course.wrappers.OneHotObservation`)
    :param layout: the grid
    :return: the batch of the ``n_states`` observations, in the order of the states
    """
    n_states = layout.n_states
    if isinstance(space, spaces.Discrete) and int(space.n) == n_states:
        return np.arange(n_states) + int(space.start)
    if isinstance(space, spaces.Box) and space.shape == (n_states,):
        return np.eye(n_states, dtype=space.dtype)
    raise ValueError(
        f"The model's observations {space} are not the {n_states} cells of {layout.name}: expected Discrete({n_states}) "
        f"or one-hot vectors Box(0, 1, ({n_states},)) (sb3_course.wrappers.OneHotObservation)"
    )


def model_values(estimate: ValueEstimate, observations: np.ndarray, action_space: spaces.Space) -> np.ndarray:
    """
    :param estimate: the model's value estimate (:func:`~sb3_course.common.value_estimates.value_estimate`)
    :param observations: the observation of every state (:func:`grid_observations`)
    :param action_space: the model's action space (``Discrete``)
    :return: ``Q(s, a)`` of every state and action, ``(n_states, n_actions)``, or ``V(s)``, ``(n_states,)``, for a model
        with a state-value estimate only
    """
    n_states = len(observations)
    if not estimate.of_actions:
        return np.asarray(estimate.estimate(observations, np.zeros(n_states, dtype=np.int64)), dtype=np.float64)
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"A value map needs Discrete actions (the arrows), got {action_space}")
    n_actions = int(action_space.n)
    # each state once per action: one batch of n_states * n_actions estimates
    batch = np.repeat(observations, n_actions, axis=0)
    actions = np.tile(np.arange(n_actions) + int(action_space.start), n_states)
    return np.asarray(estimate.estimate(batch, actions), dtype=np.float64).reshape(n_states, n_actions)


class ValueMapCallback(BaseCallback):
    """
    Every ``every`` calls, draw the model's current values on its grid env (:func:`sb3_course.planning.plot_values`:
    ``V(s) = max_a Q(s, a)`` and the greedy arrows) and log the picture: to tensorboard as the image ``values/map``
    (written with the algorithm's next dump of the logs, as SB3's images), and as ``FOLDER/values_<timesteps>.png``.

    The model is asked for its values as the other callbacks ask (:mod:`sb3_course.common.value_estimates`): the
    tabular methods (``Discrete`` observations), FQI, DQN or QR-DQN on a grid env with one-hot observations
    (:class:`~sb3_course.wrappers.OneHotObservation`); a model with ``V(s)`` only (PPO, A2C) gets its map without arrows.
    Drawing reads the model and draws no random number: a seeded run stays the same.

    :param every: draw every ``every`` calls (env steps of the vec env, as SB3's ``EvalCallback``: ``every * n_envs``
        timesteps)
    :param folder: write the PNGs there (made if missing); None: tensorboard only
    :param env: the grid env of the values; None: the training env's first env
    :param verbose: 0 no output, 1 a line per PNG written
    """

    def __init__(self, every: int = 1000, folder: str | Path | None = None, env: gym.Env | None = None, verbose: int = 0):
        super().__init__(verbose=verbose)
        self.every = every
        require_int(self, "every", 1)
        self.folder = None if folder is None else Path(folder)
        self.env = env
        # the last values drawn: Q (n_states, n_actions) or V (n_states,); the PNGs written
        self.last_values: np.ndarray | None = None
        self.written: list[Path] = []

    def _init_callback(self) -> None:
        self._estimate = value_estimate(self.model, "ValueMapCallback")
        env = self.env if self.env is not None else self.training_env.get_attr("unwrapped", [0])[0]
        self._layout = GridLayout.from_env(env)
        space = self.model.observation_space
        if isinstance(space, spaces.Box) and not all(self.training_env.env_is_wrapped(OneHotObservation)):
            raise ValueError(f"ValueMapCallback reads Box observations {space} as one-hot: wrap the env in OneHotObservation")
        self._observations = grid_observations(space, self._layout)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            self.log_map()
        return True

    def log_map(self) -> None:
        """Draw the current values now, record the picture for tensorboard and write its PNG."""
        self.last_values = model_values(self._estimate, self._observations, self.model.action_space)
        title = f"{type(self.model).__name__} on {self._layout.name}, {self.num_timesteps} steps"
        figure = plot_values(self._layout, self.last_values, title=title)
        self.logger.record("values/map", Image(figure_array(figure), "HWC"), exclude=("stdout", "log", "json", "csv"))
        if self.folder is not None:
            path = self.folder / f"values_{self.num_timesteps:09d}.png"
            figure.savefig(path)
            self.written.append(path)
            if self.verbose >= 1:
                print(f"Value map at {self.num_timesteps} steps: {path}")
