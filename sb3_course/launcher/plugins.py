"""
Our five algorithms as plugins: the values of the entry points ``sb3_course.algorithms`` that our pyproject.toml
declares (``reinforce = "sb3_course.launcher.plugins:REINFORCE"``, ...), as any other package declares its own. The
launcher finds them there and special-cases none of them (:mod:`sb3_course.launcher.registry`). The classes are
named as strings, imported when used: loading these entry points (``sb3-course algorithms``) imports no torch.
"""

from sb3_course.common.plugin import AlgorithmPlugin
from sb3_course.launcher.hyperparams_opt import (
    convert_fqi_params,
    convert_reinforce_params,
    convert_tabular_params,
    sample_fqi_params,
    sample_reinforce_params,
    sample_tabular_params,
)

# our names usable in the strings the zoo evaluates, e.g. ``policy_kwargs: "dict(features_extractor_class=DQN2013CNN)"``
ZOO_NAMES = {"DQN2013CNN": "sb3_course.policies:DQN2013CNN"}


def _hyperparams(algo: str) -> str:
    """:return: our package data ``sb3_course/hyperparams/<algo>.yml`` (in a source checkout, the link to hyperparams/)"""
    return f"sb3_course.hyperparams:{algo}.yml"


REINFORCE = AlgorithmPlugin(
    "sb3_course.reinforce:REINFORCE",
    _hyperparams("reinforce"),
    sample_reinforce_params,
    convert_reinforce_params,
    off_policy=False,
    zoo_names=ZOO_NAMES,
)
FQI = AlgorithmPlugin(
    "sb3_course.fqi:FQI", _hyperparams("fqi"), sample_fqi_params, convert_fqi_params, off_policy=True, zoo_names=ZOO_NAMES
)
# the tabular TD methods keep no replay buffer (off-policy Q-learning learns online, one update per step)
QLEARNING = AlgorithmPlugin(
    "sb3_course.tabular:QLearning",
    _hyperparams("qlearning"),
    sample_tabular_params,
    convert_tabular_params,
    off_policy=False,
    zoo_names=ZOO_NAMES,
)
SARSA = AlgorithmPlugin(
    "sb3_course.tabular:SARSA",
    _hyperparams("sarsa"),
    sample_tabular_params,
    convert_tabular_params,
    off_policy=False,
    zoo_names=ZOO_NAMES,
)
EXPECTED_SARSA = AlgorithmPlugin(
    "sb3_course.tabular:ExpectedSARSA",
    _hyperparams("expected_sarsa"),
    sample_tabular_params,
    convert_tabular_params,
    off_policy=False,
    zoo_names=ZOO_NAMES,
)
