"""sb3-course: the textbook RL algorithms, written from scratch on Stable-Baselines3 and run through the rl-zoo3 trainer."""

# importing sb3_course.envs registers GridWorld-v0 with gymnasium
from sb3_course import envs  # noqa: F401
from sb3_course.common.safe_load import safe_load
from sb3_course.common.spaces import UnsupportedSpaceError
from sb3_course.fqi import FQI
from sb3_course.offline.fqe import FQE
from sb3_course.reinforce import REINFORCE
from sb3_course.tabular import SARSA, ExpectedSARSA, QLearning
from sb3_course.version import __version__


def register_with_zoo() -> None:
    """
    Register sb3-course's algorithms, optuna samplers and converters in rl-zoo3's tables
    (``rl_zoo3.utils.ALGOS``, ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``),
    for people who drive the zoo from Python. Idempotent.
    """
    from sb3_course.zoo import register_with_zoo as _register

    _register()


__all__ = [
    "FQE",
    "FQI",
    "REINFORCE",
    "SARSA",
    "ExpectedSARSA",
    "QLearning",
    "UnsupportedSpaceError",
    "__version__",
    "register_with_zoo",
    "safe_load",
]
