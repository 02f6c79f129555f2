"""sb3-course: the textbook RL algorithms, written from scratch on Stable-Baselines3 and run through the rl-zoo3 trainer."""

import importlib
from typing import TYPE_CHECKING, Any

# importing sb3_course.envs registers GridWorld-v0 with gymnasium (it imports only gymnasium and numpy)
from sb3_course import envs  # noqa: F401
from sb3_course.version import __version__

if TYPE_CHECKING:
    from sb3_course.common.plugin import AlgorithmPlugin
    from sb3_course.common.safe_load import safe_load
    from sb3_course.common.spaces import UnsupportedSpaceError
    from sb3_course.fqi import FQI
    from sb3_course.offline.fqe import FQE
    from sb3_course.reinforce import REINFORCE
    from sb3_course.tabular import SARSA, ExpectedSARSA, QLearning

# The names of the face and their modules, imported on first use (PEP 562): ``import sb3_course`` (and so the
# ``sb3-course`` launcher, before a command runs) imports neither torch nor Stable-Baselines3
_LAZY: dict[str, str] = {
    "AlgorithmPlugin": "sb3_course.common.plugin",
    "FQE": "sb3_course.offline.fqe",
    "FQI": "sb3_course.fqi",
    "REINFORCE": "sb3_course.reinforce",
    "SARSA": "sb3_course.tabular",
    "ExpectedSARSA": "sb3_course.tabular",
    "QLearning": "sb3_course.tabular",
    "UnsupportedSpaceError": "sb3_course.common.spaces",
    "safe_load": "sb3_course.common.safe_load",
}


def __getattr__(name: str) -> Any:
    """:return: the face's ``name``, imported from its module the first time it is asked for"""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value  # (found directly next time)
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


def register_with_zoo() -> None:
    """
    Register the algorithms of the installed plugins (sb3-course's own among them: the entry points
    ``sb3_course.algorithms``), their optuna samplers and converters in rl-zoo3's tables (``rl_zoo3.utils.ALGOS``,
    ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``), for people who drive the zoo from
    Python. Idempotent.
    """
    from sb3_course.launcher.zoo import register_with_zoo as _register

    _register()


__all__ = [
    "FQE",
    "FQI",
    "REINFORCE",
    "SARSA",
    "AlgorithmPlugin",
    "ExpectedSARSA",
    "QLearning",
    "UnsupportedSpaceError",
    "__version__",
    "register_with_zoo",
    "safe_load",
]
