"""
What ``sb3-course train`` checks of its hyperparameters and conf file before any env or step, so that a mistake is one
line (:mod:`sb3_course.launcher.errors`): an unknown key lists the valid ones; the ranges of the keys with one meaning
everywhere (:data:`VALUE_RANGES`); ``policy_kwargs``' keywords and layer sizes. Each check raises a ``ValueError``.
"""

import importlib
import importlib.util
import inspect
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from difflib import get_close_matches
from pathlib import Path
from typing import Any

import yaml

from sb3_course.launcher.errors import one_line
from sb3_course.launcher.zoo import patched

# The keys of a yml entry that rl_zoo3's ExperimentManager takes for itself before the rest goes to the algorithm's
# constructor (read_hyperparameters, _preprocess_hyperparams, _preprocess_normalization, _preprocess_action_noise).
# ``normalize_kwargs`` is not one: the zoo builds it from ``normalize``, and in a yml it would reach the constructor.
ZOO_KEYS: dict[str, str | None] = {
    "n_timesteps": "a number",
    "policy": None,
    "n_envs": "an integer",
    "normalize": None,
    "frame_stack": "an integer",
    "env_wrapper": None,
    "vec_env_wrapper": None,
    "callback": None,
    "monitor_kwargs": None,
    "env_kwargs": None,
    "noise_type": None,
    "noise_std": "a number",
}
# constructor parameters that the zoo passes itself, from these options
LAUNCHER_SET = {"env": "--env", "seed": "--seed", "verbose": "--verbose", "device": "--device", "tensorboard_log": "-tb"}
NOT_KEYS = ("self", "policy", "_init_setup_model", *LAUNCHER_SET)
# the zoo turns these into schedules: a number, or "lin_<initial value>"
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")
# strings the zoo eval()s (in rl_zoo3.exp_manager) and dotted names it imports
EVALUATED_KEYS = ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs", "monitor_kwargs", "normalize")
IMPORTED_KEYS = ("env_wrapper", "vec_env_wrapper", "callback")


def _is_integer(value: Any) -> bool:
    """:return: whether ``value`` is an integer (Python's or numpy's; a bool is not one here)"""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    """:return: whether ``value`` is a finite real number (Python's or numpy's; a bool is not one here)"""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _is_train_freq(value: Any) -> bool:
    """:return: whether SB3's off-policy algorithms take ``value`` as ``train_freq``: N or (N, "step" / "episode")"""
    if isinstance(value, list | tuple):
        return len(value) == 2 and _is_integer(value[0]) and value[0] >= 1 and value[1] in ("step", "episode")
    return _is_integer(value) and value >= 1


def _in_unit(value: Any) -> bool:
    return _is_number(value) and 0 <= value <= 1


_UNIT = ("a number in [0, 1]", _in_unit)
_POSITIVE_INTEGER = ("an integer >= 1", lambda value: _is_integer(value) and value >= 1)
# Values with one meaning wherever they are keys (the zoo's own, SB3's, sb3-contrib's and our algorithms'): what is
# accepted and its test, on every value but a string (checked as such) or a callable (a .py conf's schedule).
VALUE_RANGES: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "n_envs": _POSITIVE_INTEGER,
    "n_timesteps": ("a number >= 1", lambda value: _is_number(value) and value >= 1),
    "frame_stack": ("None or an integer >= 1", lambda value: value is None or (_is_integer(value) and value >= 1)),
    "noise_std": ("None or a number >= 0", lambda value: value is None or (_is_number(value) and value >= 0)),
    "gamma": _UNIT,
    "gae_lambda": _UNIT,
    "tau": _UNIT,
    "exploration_fraction": _UNIT,
    "exploration_initial_eps": _UNIT,
    "exploration_final_eps": _UNIT,
    "learning_rate": (
        "a finite number > 0 or a schedule 'lin_<initial value > 0>'",
        lambda value: _is_number(value) and value > 0,
    ),
    "n_steps": _POSITIVE_INTEGER,
    "batch_size": _POSITIVE_INTEGER,
    "buffer_size": _POSITIVE_INTEGER,
    "n_epochs": _POSITIVE_INTEGER,
    "target_update_interval": _POSITIVE_INTEGER,
    "learning_starts": ("an integer >= 0", lambda value: _is_integer(value) and value >= 0),
    "gradient_steps": (
        "an integer >= 1, or -1 (as many as the steps collected)",
        lambda value: _is_integer(value) and (value >= 1 or value == -1),
    ),
    "train_freq": ("an integer >= 1 or a pair [N >= 1, 'step' or 'episode']", _is_train_freq),
}
# the zoo's action noise: a noise_type containing one of these (rl_zoo3's _preprocess_action_noise)
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")
# the keys of net_arch as a dict: the actor's, the critic's of on-policy and off-policy algorithms
NET_ARCH_KEYS = ("pi", "vf", "qf")
# what a policy's constructor gets from the algorithm, not from policy_kwargs
POLICY_SET = ("self", "observation_space", "action_space", "lr_schedule")


def did_you_mean(unknown: list[str], valid: list[str]) -> str:
    """:return: ``": did you mean 'x'?"`` naming the valid names closest to the unknown ones (empty if none is close)"""
    close = {name: match[0] for name in unknown if (match := get_close_matches(str(name), valid, 1))}
    hint = " or ".join(f"{match!r}" + (f" for {name!r}" if len(unknown) > 1 else "") for name, match in close.items())
    return f": did you mean {hint}?" if hint else ""


def valid_keys(algo_class: type) -> list[str]:
    """
    :param algo_class: the algorithm of ``--algo``
    :return: the hyperparameters a yml entry or ``-params`` may set for it: its constructor's parameters (less those
        the zoo passes itself) and the zoo's own keys
    """
    parameters = inspect.signature(algo_class).parameters
    return sorted({*(name for name in parameters if name not in NOT_KEYS), *ZOO_KEYS})


def _expected_type(annotation: Any) -> str | None:
    """:return: what a number-typed annotation (``int``, ``float | None``, ``bool``) accepts, None for other types"""
    union = typing.get_origin(annotation) in (typing.Union, types.UnionType)
    kinds = [kind for kind in (typing.get_args(annotation) if union else (annotation,)) if kind is not type(None)]
    if not kinds or not all(kind in (int, float, bool) for kind in kinds):
        return None
    return "a number" if float in kinds else "an integer" if int in kinds else "True or False"


def _annotations(algo_class: type) -> dict[str, Any]:
    """:return: the constructor's annotations, evaluated where they can be (SB3's name a class it imports lazily)"""
    try:
        parameters = inspect.signature(algo_class, eval_str=True).parameters
    except (NameError, TypeError, SyntaxError):
        parameters = inspect.signature(algo_class).parameters
    return {name: parameter.annotation for name, parameter in parameters.items()}


def _unknown_keys(algo: str, algo_class: type, hyperparams: dict[str, Any], origin: Callable[[str], str]) -> None:
    for key in hyperparams:
        if key in LAUNCHER_SET:
            raise ValueError(
                f"Invalid hyperparameter {key!r} (from {origin(key)}): sb3-course train sets it from "
                f"its option {LAUNCHER_SET[key]}"
            )
    parameters = inspect.signature(algo_class).parameters.values()
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters):
        return  # takes any keyword
    valid = valid_keys(algo_class)
    unknown = [key for key in hyperparams if key not in valid]
    if unknown:
        raise ValueError(
            f"Unknown hyperparameter{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for --algo {algo} "
            f"(from {', '.join(sorted({origin(key) for key in unknown}))}){did_you_mean(unknown, valid)} "
            f"Valid keys: {', '.join(valid)}"
        )


def _classes_named(value: Any) -> Iterator[tuple[str, Any]]:
    """The ``(dotted name, kwargs)`` of an ``env_wrapper`` / ``callback`` entry, as the zoo reads it."""
    for item in value if isinstance(value, list) else [value]:
        if isinstance(item, str):
            yield item, {}
        elif isinstance(item, dict) and len(item) == 1:
            yield next(iter(item.items()))


def _check_imported(key: str, value: Any, where: str) -> None:
    for name, kwargs in _classes_named(value):
        module_name, _, class_name = name.rpartition(".")
        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError, ValueError) as error:
            raise ValueError(f"Invalid {key} {name!r} (from {where}): cannot import it ({error})") from error
        if not isinstance(kwargs, dict):
            raise ValueError(f"Invalid {key} {name!r} (from {where}): its arguments are {kwargs!r}, expected a mapping")
        try:
            parameters = inspect.signature(cls).parameters
        except (TypeError, ValueError):
            continue  # no signature to check the arguments against
        if not any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
            unknown = sorted(set(kwargs) - set(parameters))
            if unknown:
                raise ValueError(
                    f"Invalid {key} {name!r} (from {where}): unknown argument(s) "
                    f"{', '.join(map(repr, unknown))}; {cls.__name__} takes {', '.join(parameters)}"
                )


def check_hyperparameters(algo: str, algo_class: type, hyperparams: dict[str, Any], origin: Callable[[str], str]) -> None:
    """
    Check the hyperparameters the zoo is about to use: keys, required ones, and the values the zoo itself reads
    (number types, schedules, the strings it evaluates, the classes it imports).

    :param algo: the ``--algo`` name
    :param algo_class: its class
    :param hyperparams: the yml entry updated with ``-params`` (and an Optuna trial's parameters)
    :param origin: where a key comes from (``"-params"``, the yml entry), for the messages
    :raises ValueError: naming the key, its value and what is accepted
    """
    _unknown_keys(algo, algo_class, hyperparams, origin)
    for key in ("policy", "n_timesteps"):
        if key not in hyperparams:
            fix = "e.g. policy: 'MlpPolicy'" if key == "policy" else "or pass -n"
            raise ValueError(f"Missing hyperparameter {key!r} for --algo {algo} in {origin(key)}: add it ({fix})")
    annotations = _annotations(algo_class)
    for key, value in hyperparams.items():
        kind = ZOO_KEYS[key] if key in ZOO_KEYS else _expected_type(annotations.get(key))
        _check_value(key, value, kind, origin(key))
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None and (not isinstance(noise_type, str) or not any(name in noise_type for name in NOISE_TYPES)):
        raise ValueError(
            f"Invalid noise_type={noise_type!r} (from {origin('noise_type')}): expected None or "
            f"{' or '.join(map(repr, NOISE_TYPES))}"
        )
    if noise_type is not None and "noise_std" not in hyperparams:
        raise ValueError(f"Missing hyperparameter 'noise_std' for noise_type={noise_type!r} (from {origin('noise_type')})")
    if "policy_kwargs" in hyperparams:
        _check_policy_kwargs(algo, algo_class, hyperparams, origin("policy_kwargs"))


def _net_arch_error(net_arch: Any) -> str | None:
    """:return: what is wrong with a ``net_arch`` (None when SB3's and our policies take it)"""
    layers = "a list of layer sizes, integers >= 1 (e.g. [64, 64])"
    if net_arch is None:
        return None
    if isinstance(net_arch, list) and len(net_arch) == 1 and isinstance(net_arch[0], dict):
        net_arch = net_arch[0]  # SB3 < 1.8's form, which SB3 still converts
    if isinstance(net_arch, dict):
        for name, sizes in net_arch.items():
            if name not in NET_ARCH_KEYS:
                return f"its key {name!r} is none of {', '.join(map(repr, NET_ARCH_KEYS))}"
            if not isinstance(sizes, list) or not all(_is_integer(size) and size >= 1 for size in sizes):
                return f"its {name}={sizes!r} is not {layers}"
        return None
    if isinstance(net_arch, list) and all(_is_integer(size) and size >= 1 for size in net_arch):
        return None
    return f"expected {layers}, or a dict of such lists by network, e.g. dict(pi=[64], vf=[64])"


def _keywords(cls: type) -> set[str] | None:
    """:return: the keywords ``cls(...)`` takes, through the ``**kwargs`` its ``__init__`` passes to its bases (None: any)"""
    names: set[str] = set()
    variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            parameters = inspect.signature(vars(klass)["__init__"]).parameters.values()
            names |= {parameter.name for parameter in parameters if parameter.kind not in variadic}
            if all(parameter.kind is not inspect.Parameter.VAR_KEYWORD for parameter in parameters):
                return names - {"self"}
    return None


def _check_policy_kwargs(algo: str, algo_class: type, hyperparams: dict[str, Any], where: str) -> None:
    """
    Check ``policy_kwargs`` (a dict, or the string the zoo evaluates): the policy's keywords, ``net_arch``'s layer
    sizes, ``activation_fn`` a torch module class.
    """
    import rl_zoo3.exp_manager
    from torch import nn

    from sb3_course.common.safe_load import policy_classes

    value = hyperparams["policy_kwargs"]
    # (a string that does not evaluate is refused by _check_value first)
    policy_kwargs = eval(value, vars(rl_zoo3.exp_manager)) if isinstance(value, str) else value
    if policy_kwargs is None:
        return
    if not isinstance(policy_kwargs, dict) or not all(isinstance(name, str) for name in policy_kwargs):
        raise ValueError(
            f"Invalid policy_kwargs={value!r} (from {where}): expected a dict of keyword arguments, "
            "e.g. dict(net_arch=[64, 64]), or a string of one"
        )
    why = _net_arch_error(policy_kwargs.get("net_arch"))
    if why is not None:
        raise ValueError(f"Invalid policy_kwargs net_arch={policy_kwargs['net_arch']!r} (from {where}): {why}")
    activation_fn = policy_kwargs.get("activation_fn")
    if activation_fn is not None and not (isinstance(activation_fn, type) and issubclass(activation_fn, nn.Module)):
        raise ValueError(
            f"Invalid policy_kwargs activation_fn={activation_fn!r} (from {where}): expected a torch "
            "module class, e.g. nn.ReLU"
        )
    policy = hyperparams.get("policy")
    if not isinstance(policy, str) or policy not in getattr(algo_class, "policy_aliases", {}):
        return  # a policy class of the user's: its keywords are its own
    # the algorithm's policies: the one named and those it may build for other spaces (FQI's CEM policy for Box)
    keywords = [_keywords(cls) for cls in policy_classes(algo_class)]
    if any(names is None for names in keywords):
        return
    valid = sorted(set().union(*keywords) - set(POLICY_SET))  # type: ignore[arg-type]
    unknown = [name for name in policy_kwargs if name not in valid]
    if unknown:
        raise ValueError(
            f"Unknown policy_kwargs key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for {policy} of "
            f"--algo {algo} (from {where}){did_you_mean(unknown, valid)} Valid keys: {', '.join(valid)}"
        )


def _is_schedule(value: str) -> bool:
    """:return: whether the zoo reads ``value`` as a schedule, ``"<name>_<initial value>"`` (e.g. ``"lin_0.001"``)"""
    try:
        float(value.partition("_")[2])
    except ValueError:
        return False
    return value.count("_") == 1


def _string_number_hint(value: str) -> str:
    """:return: a hint for a number given as a string (YAML 1.1 reads ``1e-4`` as one), else ``""``"""
    try:
        float(value)
    except ValueError:
        return ""
    return " (a number written as a string: YAML reads 1e-4 as one, write 1.0e-4; -params: write it unquoted)"


def _check_value(key: str, value: Any, kind: str | None, where: str) -> None:
    """
    :param kind: what the key's type accepts when it is a number type (``"an integer"``...), else None
    :param where: where the key comes from
    """
    if not isinstance(value, str) and not callable(value) and key in VALUE_RANGES:
        accepted, test = VALUE_RANGES[key]
        if not test(value):
            raise ValueError(f"Invalid {key}={value!r} (from {where}): expected {accepted}")
    if isinstance(value, str) and key in SCHEDULE_KEYS:
        if not _is_schedule(value):
            raise ValueError(
                f"Invalid {key}={value!r} (from {where}): expected a number or a linear schedule "
                f"'lin_<initial value>', e.g. 'lin_0.001'{_string_number_hint(value)}"
            )
        if key in VALUE_RANGES and not VALUE_RANGES[key][1](float(value.partition("_")[2])):
            raise ValueError(f"Invalid {key}={value!r} (from {where}): expected {VALUE_RANGES[key][0]}")
    elif isinstance(value, str) and kind is not None:
        raise ValueError(f"Invalid {key}={value!r} (from {where}): expected {kind}{_string_number_hint(value)}")
    elif isinstance(value, str) and key in EVALUATED_KEYS:
        import rl_zoo3.exp_manager

        try:
            eval(value, vars(rl_zoo3.exp_manager))  # as the zoo will, where register_with_zoo puts our names
        except Exception as error:
            raise ValueError(f"Invalid {key}={value!r} (from {where}): {type(error).__name__}: {error}") from error
    elif key in IMPORTED_KEYS:
        _check_imported(key, value, where)


def importable(module: str) -> bool:
    """:return: whether ``import module`` finds it (without importing it, but for its parent packages)"""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package missing, an empty or relative name
        return False


def conf_entry(config: str, env_id: str, is_atari: bool) -> str | None:
    """
    Check a yml conf file as the zoo reads it (``ExperimentManager.read_hyperparameters``).

    :param config: the ``--conf-file`` (a ``.py`` file or a module: only whether the module can be imported)
    :param env_id: the ``--env``
    :param is_atari: whether the zoo takes it for an Atari env (then it falls back on the ``atari`` entry)
    :return: the entry the zoo will use (None for a conf that is not yml)
    """
    if not config.endswith((".yml", ".yaml", ".py")) and not importable(config):
        raise ValueError(
            f"Invalid --conf-file {config!r}: neither a .yml / .py file nor a Python module that can be "
            "imported (a module is named as in an import, e.g. my_package.hyperparams)"
        )
    if not config.endswith((".yml", ".yaml")):
        return None
    if not Path(config).is_file():
        raise ValueError(f"Invalid --conf-file {config!r}: no such file")
    try:
        with open(config) as file:
            content = yaml.safe_load(file)
    except yaml.YAMLError as error:
        raise ValueError(f"Invalid --conf-file {config!r}: not YAML ({one_line(str(error))})") from error
    if not isinstance(content, dict) or not content:
        found = "it is empty" if not content else f"it holds a {type(content).__name__}"
        raise ValueError(
            f"Invalid --conf-file {config!r}: {found}; expected a mapping of env ids (or 'default') to "
            "hyperparameters, e.g. {'CartPole-v1': {'policy': 'MlpPolicy', 'n_timesteps': 10000}}"
        )
    # the zoo's order: the env's own entry, Atari's, the default one
    entry = env_id if env_id in content else "atari" if is_atari else "default"
    if entry not in content:
        raise ValueError(
            f"No entry for --env {env_id!r} (nor {entry!r}) in --conf-file {config!r}: its entries are "
            f"{', '.join(map(repr, content))}"
        )
    if not isinstance(content[entry], dict):
        raise ValueError(
            f"Invalid --conf-file {config!r}: its entry {entry!r} is {content[entry]!r}, expected a mapping of hyperparameters"
        )
    return entry


@contextmanager
def checked_hyperparameters() -> Iterator[None]:
    """Make the zoo's ``ExperimentManager`` check its conf file and hyperparameters as it reads them."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    read = ExperimentManager.read_hyperparameters

    def read_checked(self: ExperimentManager) -> tuple[dict[str, Any], dict[str, Any]]:
        entry = conf_entry(self.config, self.env_name.gym_id, self._is_atari)
        hyperparams, saved_hyperparams = read(self)
        if self.n_timesteps > 0:
            hyperparams.setdefault("n_timesteps", self.n_timesteps)  # (the zoo deletes the key even with -n)
        given = self.custom_hyperparams or {}
        in_conf = repr(self.config) if entry is None else f"{self.config!r} entry {entry!r}"
        check_hyperparameters(self.algo, ALGOS[self.algo], hyperparams, lambda key: "-params" if key in given else in_conf)
        return hyperparams, saved_hyperparams

    with patched(ExperimentManager, "read_hyperparameters", read_checked):
        yield
