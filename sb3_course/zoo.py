"""
Glue between sb3-course and rl-zoo3: register our algorithms, optuna samplers and default hyperparameter files
in the zoo's own tables, so that the zoo's ``train``/``enjoy``/``record_video`` run them unchanged.

To add an algorithm, write its sampler/converter below and add one line to ``OUR_ALGOS``.
"""

import importlib
import importlib.resources
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torch import nn

if TYPE_CHECKING:
    from optuna.trial import BaseTrial

# Signatures of the zoo's optuna sampler and converter tables (rl_zoo3.hyperparams_opt)
Sampler = Callable[["BaseTrial", int, int, dict], dict[str, Any]]
Converter = Callable[[dict[str, Any]], dict[str, Any]]

_MISSING = object()


@contextmanager
def patched(owner: Any, name: str, value: Any) -> Iterator[None]:
    """
    Set the attribute ``name`` of ``owner`` (a class or a module of the zoo, SB3, argparse...) for the block, then
    restore it, or remove it where ``owner`` only inherited it: how the launcher changes the zoo without forking it.
    """
    saved = vars(owner).get(name, _MISSING)
    setattr(owner, name, value)
    try:
        yield
    finally:
        if saved is _MISSING:
            delattr(owner, name)
        else:
            setattr(owner, name, saved)


_NET_ARCH: dict[str, dict[str, list[int]]] = {
    "tiny": dict(pi=[64], vf=[64]),
    "small": dict(pi=[64, 64], vf=[64, 64]),
    "medium": dict(pi=[256, 256], vf=[256, 256]),
}
_ACTIVATION_FN: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
}


def convert_reinforce_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial (``trial.params``) into REINFORCE constructor kwargs.
    Mirrors ``rl_zoo3.hyperparams_opt.convert_onpolicy_params`` (used by the zoo for ``--trial-id``).

    :param sampled_params: the trial's parameters, as sampled by ``sample_reinforce_params``
    :return: keyword arguments for ``REINFORCE``
    """
    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    if "one_minus_baseline_decay" in hyperparams:
        hyperparams["baseline_decay"] = 1 - hyperparams.pop("one_minus_baseline_decay")
    net_arch = _NET_ARCH[hyperparams.pop("net_arch")]
    activation_fn = _ACTIVATION_FN[hyperparams.pop("activation_fn")]
    return {"policy_kwargs": {"net_arch": net_arch, "activation_fn": activation_fn}, **hyperparams}


def sample_reinforce_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for REINFORCE hyperparameters (same signature as the zoo's samplers).

    :param trial: the optuna trial (``optuna.Trial`` or ``optuna.trial.FixedTrial``)
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments (HER settings), unused
    :return: keyword arguments for ``REINFORCE``
    """
    baseline = trial.suggest_categorical("baseline", ["none", "mean", "value"])
    sampled_params: dict[str, Any] = {
        "n_episodes": trial.suggest_categorical("n_episodes", [1, 2, 4, 8, 16, 32]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 0.01, log=True),
        "baseline": baseline,
        "normalize_advantage": trial.suggest_categorical("normalize_advantage", [False, True]),
        "ent_coef": trial.suggest_float("ent_coef", 0.00000001, 0.1, log=True),
        "max_grad_norm": trial.suggest_float("max_grad_norm", 0.3, 5.0),
        "net_arch": trial.suggest_categorical("net_arch", ["tiny", "small", "medium"]),
        "activation_fn": trial.suggest_categorical("activation_fn", ["tanh", "relu"]),
    }
    # Conditional parameters: only sampled when the baseline uses them
    if baseline == "mean":
        sampled_params["one_minus_baseline_decay"] = trial.suggest_float("one_minus_baseline_decay", 0.001, 0.5, log=True)
    elif baseline == "value":
        sampled_params["n_value_epochs"] = trial.suggest_categorical("n_value_epochs", [1, 5, 10, 20])
    # Display true values
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_reinforce_params(sampled_params)


def convert_fqi_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial into FQI constructor kwargs.

    :param sampled_params: the trial's parameters, as sampled by ``sample_fqi_params``
    :return: keyword arguments for ``FQI``
    """
    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    net_arch = {"tiny": [64], "small": [64, 64], "medium": [256, 256]}[hyperparams.pop("net_arch")]
    return {"policy_kwargs": {"net_arch": net_arch, "n_critics": hyperparams.pop("n_critics", 1)}, **hyperparams}


def sample_fqi_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for FQI hyperparameters (same signature as the zoo's samplers): N, K, S, the regression and its damping.

    :param trial: the optuna trial
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments, unused
    :return: keyword arguments for ``FQI``
    """
    sampled_params: dict[str, Any] = {
        "train_freq": trial.suggest_categorical("train_freq", [250, 500, 1000, 2000, 5000]),
        "n_iterations": trial.suggest_categorical("n_iterations", [1, 2, 5, 10, 20]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [50, 100, 200, 500]),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 0.01, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.5),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "double_q": trial.suggest_categorical("double_q", [False, True]),
        "loss": trial.suggest_categorical("loss", ["huber", "mse"]),
        "iterate_averaging": trial.suggest_categorical("iterate_averaging", [0.0, 0.3, 0.5]),
        "net_arch": trial.suggest_categorical("net_arch", ["tiny", "small", "medium"]),
        "n_critics": trial.suggest_categorical("n_critics", [1, 2, 3]),
    }
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_fqi_params(sampled_params)


def convert_tabular_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Convert the raw values stored in an optuna trial into QLearning / SARSA / ExpectedSARSA constructor kwargs.

    :param sampled_params: the trial's parameters, as sampled by ``sample_tabular_params``
    :return: keyword arguments for the tabular algorithms
    """
    hyperparams = sampled_params.copy()
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    return {"policy_kwargs": {"initial_q": hyperparams.pop("initial_q")}, **hyperparams}


def sample_tabular_params(trial: "BaseTrial", n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for the tabular TD methods (QLearning, SARSA, ExpectedSARSA), same signature as the zoo's samplers.

    :param trial: the optuna trial
    :param n_actions: dimension of a continuous action space (0 for discrete), unused
    :param n_envs: number of parallel envs, unused
    :param additional_args: extra zoo arguments, unused
    :return: keyword arguments for the tabular algorithms
    """
    sampled_params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 0.01, 1.0, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.1, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.8),
        "exploration_initial_eps": trial.suggest_float("exploration_initial_eps", 0.1, 1.0),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "initial_q": trial.suggest_categorical("initial_q", [0.0, 1.0]),
    }
    trial.set_user_attr("gamma", 1 - sampled_params["one_minus_gamma"])
    return convert_tabular_params(sampled_params)


@dataclass(frozen=True)
class ZooAlgo:
    """
    How one of our algorithms plugs into the zoo.

    :param class_path: ``"module:ClassName"``, imported lazily by ``register_with_zoo()``
    :param sampler: optuna sampler for ``-optimize`` (None: no hyperparameter search)
    :param converter: turns ``trial.params`` back into constructor kwargs (None: no ``--trial-id`` loading)
    :param off_policy: whether the algorithm has a replay buffer (shrunk to 1 by ``sb3-course enjoy``)
    """

    class_path: str
    sampler: Sampler | None = None
    converter: Converter | None = None
    off_policy: bool = False

    def load_class(self) -> type:
        """
        :return: the algorithm class
        """
        return _import(self.class_path)


def _import(path: str) -> Any:
    """:return: the object at ``"module:name"``, imported now (our modules are imported lazily)"""
    module_name, name = path.split(":")
    return getattr(importlib.import_module(module_name), name)


# The zoo's --algo name of each of our algorithms: one line each
OUR_ALGOS: dict[str, ZooAlgo] = {
    "reinforce": ZooAlgo("sb3_course.reinforce:REINFORCE", sample_reinforce_params, convert_reinforce_params),
    "fqi": ZooAlgo("sb3_course.fqi:FQI", sample_fqi_params, convert_fqi_params, off_policy=True),
    # tabular TD methods: no replay buffer (off-policy Q-learning learns online, one update per step)
    "qlearning": ZooAlgo("sb3_course.tabular:QLearning", sample_tabular_params, convert_tabular_params),
    "sarsa": ZooAlgo("sb3_course.tabular:SARSA", sample_tabular_params, convert_tabular_params),
    "expected_sarsa": ZooAlgo("sb3_course.tabular:ExpectedSARSA", sample_tabular_params, convert_tabular_params),
}

# Our algorithms with a replay buffer. The zoo's enjoy()/record_video only shrink the buffer of a hard-coded
# list (off_policy_algos); sb3_course.cli passes buffer_size=1 for these ones (see cli_files.checked_loading).
OFF_POLICY: frozenset[str] = frozenset(name for name, spec in OUR_ALGOS.items() if spec.off_policy)


# Our names usable inside the strings the zoo eval()s, e.g. ``policy_kwargs: "dict(features_extractor_class=DQN2013CNN)"``
ZOO_NAMES: dict[str, str] = {
    "DQN2013CNN": "sb3_course.policies:DQN2013CNN",
}
# The zoo modules whose globals those strings are eval()'d in: exp_manager for the yml's policy_kwargs /
# replay_buffer_kwargs (ExperimentManager._preprocess_hyperparams), utils for ``-params`` (StoreDict)
_ZOO_EVAL_MODULES = ("rl_zoo3.exp_manager", "rl_zoo3.utils")


def register_with_zoo() -> None:
    """
    Put our algorithms into ``rl_zoo3.utils.ALGOS`` and their samplers/converters into
    ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``.
    The zoo's dicts are mutated in place (train/enjoy/record_video imported them by reference). Idempotent.

    Also puts the names of ``ZOO_NAMES`` (``DQN2013CNN``) into the globals of ``rl_zoo3.exp_manager`` and
    ``rl_zoo3.utils``, where the zoo evaluates the yml's ``policy_kwargs`` strings and the ``-params`` values, so
    that ``policy_kwargs: "dict(features_extractor_class=DQN2013CNN, net_arch=[])"`` works in a hyperparameter file
    and on the command line, as the zoo's own names (``nn``, ``th``) do.
    """
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    for name, spec in OUR_ALGOS.items():
        ALGOS[name] = spec.load_class()
        # (the zoo's dicts are typed by their first values, hence the ignores)
        if spec.sampler is not None:
            HYPERPARAMS_SAMPLER[name] = spec.sampler  # type: ignore[assignment]
        if spec.converter is not None:
            HYPERPARAMS_CONVERTER[name] = spec.converter  # type: ignore[assignment]
    for module_name in _ZOO_EVAL_MODULES:
        module = importlib.import_module(module_name)
        for name, path in ZOO_NAMES.items():
            setattr(module, name, _import(path))


def default_conf_file(algo: str) -> Path:
    """
    Path of our default hyperparameter file for ``algo``: the package data ``sb3_course/hyperparams/<algo>.yml``
    (in a source checkout a link to the repository's ``hyperparams/``).

    :param algo: the zoo name of the algorithm (e.g. ``"reinforce"``)
    :return: the path of the file (which may not exist, for an algorithm without one)
    """
    # the zoo opens a path on disk, not a resource inside a zip; resolved through the link of a source checkout
    return Path(str(importlib.resources.files("sb3_course.hyperparams") / f"{algo}.yml")).resolve()


def shipped_conf_file(algo: str) -> Path:
    """
    The hyperparameter file ``sb3-course train`` uses by default for ``algo``: ours for our algorithms
    (:func:`default_conf_file`), the zoo's own ``rl_zoo3/hyperparams/<algo>.yml`` for the stock ones.

    :param algo: the zoo name of the algorithm (e.g. ``"fqi"``, ``"dqn"``)
    :return: the path of the file
    """
    if algo in OUR_ALGOS:
        return default_conf_file(algo)
    import rl_zoo3

    return Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
