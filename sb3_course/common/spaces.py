"""Checks of the observation and action spaces an algorithm supports, with errors that list what is accepted."""

from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = ["UnsupportedSpaceError", "check_spaces"]


class UnsupportedSpaceError(ValueError, AssertionError):
    """
    An observation or action space an algorithm, policy or wrapper does not support. A ``ValueError`` like every
    bad input here, and an ``AssertionError`` as SB3 raises for unsupported spaces (``supported_action_spaces``), so
    code written for SB3 (``except AssertionError``) catches it too.
    """


def _names(space_types: tuple[type[spaces.Space], ...]) -> str:
    return ", ".join(space_type.__name__ for space_type in space_types)


def check_spaces(
    model: BaseAlgorithm,
    observation_spaces: tuple[type[spaces.Space], ...],
    action_spaces: tuple[type[spaces.Space], ...],
) -> None:
    """
    Raise an :class:`UnsupportedSpaceError` naming the space when ``model``'s observation or action space is not
    supported.

    ``Dict`` observations may only hold non-nested supported spaces.

    :param model: the algorithm, after ``BaseAlgorithm.__init__`` has set its spaces
    :param observation_spaces: the supported observation space types
    :param action_spaces: the supported action space types
    """
    name = type(model).__name__
    if not isinstance(model.action_space, action_spaces):
        raise UnsupportedSpaceError(
            f"{name} does not support the action space {model.action_space}; supported action spaces: {_names(action_spaces)}"
        )
    if isinstance(model.action_space, spaces.MultiBinary) and not isinstance(model.action_space.n, int):
        raise UnsupportedSpaceError(
            f"{name} does not support the multi-dimensional action space {model.action_space}: flatten it to MultiBinary(n)"
        )
    observation_space = model.observation_space
    subspaces = list(observation_space.spaces.values()) if isinstance(observation_space, spaces.Dict) else []
    flat_types = tuple(space_type for space_type in observation_spaces if space_type is not spaces.Dict)
    if not isinstance(observation_space, observation_spaces) or not all(isinstance(s, flat_types) for s in subspaces):
        dict_note = " (a Dict of the others, not nested)" if spaces.Dict in observation_spaces else ""
        raise UnsupportedSpaceError(
            f"{name} does not support the observation space {observation_space}; supported observation spaces: "
            f"{_names(observation_spaces)}{dict_note}"
        )
