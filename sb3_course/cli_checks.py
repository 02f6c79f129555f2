"""
What ``sb3-course`` checks before the zoo builds an env or takes a step, so that a mistake is reported in one line
(:mod:`sb3_course.cli_errors`) rather than deep inside a library: the hyperparameters of ``train`` (an unknown key
lists the algorithm's valid ones), its conf file, the model zips of ``train -i`` / ``enjoy`` / ``record-video`` /
``collect --model`` (whether ``--algo``'s algorithm saved them), and dataset ids. Each check raises a ``ValueError``.
"""

import importlib
import inspect
import types
import typing
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from difflib import get_close_matches
from pathlib import Path
from typing import Any

import yaml

from sb3_course.cli_errors import one_line
from sb3_course.zoo import OFF_POLICY, patched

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
            raise ValueError(f"Invalid hyperparameter {key!r} (from {origin(key)}): sb3-course train sets it from "
                             f"its option {LAUNCHER_SET[key]}")  # fmt: skip
    parameters = inspect.signature(algo_class).parameters.values()
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters):
        return  # takes any keyword
    valid = valid_keys(algo_class)
    unknown = [key for key in hyperparams if key not in valid]
    if unknown:
        close = {key: match[0] for key in unknown if (match := get_close_matches(key, valid, 1))}
        hint = " or ".join(f"{match!r}" + (f" for {key!r}" if len(unknown) > 1 else "") for key, match in close.items())
        raise ValueError(
            f"Unknown hyperparameter{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for --algo {algo} "
            f"(from {', '.join(sorted({origin(key) for key in unknown}))}){f': did you mean {hint}?' if hint else ''} "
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
                raise ValueError(f"Invalid {key} {name!r} (from {where}): unknown argument(s) "
                                 f"{', '.join(map(repr, unknown))}; {cls.__name__} takes {', '.join(parameters)}")  # fmt: skip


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
    if isinstance(value, str) and key in SCHEDULE_KEYS:
        if not _is_schedule(value):
            raise ValueError(f"Invalid {key}={value!r} (from {where}): expected a number or a linear schedule "
                             f"'lin_<initial value>', e.g. 'lin_0.001'{_string_number_hint(value)}")  # fmt: skip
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


def conf_entry(config: str, env_id: str, is_atari: bool) -> str | None:
    """
    Check a yml conf file as the zoo reads it (``ExperimentManager.read_hyperparameters``).

    :param config: the ``--conf-file`` (a ``.py`` file or a module: not checked)
    :param env_id: the ``--env``
    :param is_atari: whether the zoo takes it for an Atari env (then it falls back on the ``atari`` entry)
    :return: the entry the zoo will use (None for a conf that is not yml)
    """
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
        raise ValueError(f"Invalid --conf-file {config!r}: {found}; expected a mapping of env ids (or 'default') to "
                         "hyperparameters, e.g. {'CartPole-v1': {'policy': 'MlpPolicy', 'n_timesteps': 10000}}")  # fmt: skip
    # the zoo's order: the env's own entry, Atari's, the default one
    entry = env_id if env_id in content else "atari" if is_atari else "default"
    if entry not in content:
        raise ValueError(f"No entry for --env {env_id!r} (nor {entry!r}) in --conf-file {config!r}: its entries are "
                         f"{', '.join(map(repr, content))}")  # fmt: skip
    if not isinstance(content[entry], dict):
        raise ValueError(f"Invalid --conf-file {config!r}: its entry {entry!r} is {content[entry]!r}, expected a mapping "
                         "of hyperparameters")  # fmt: skip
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


def model_file(path: str | Path, option: str) -> Path:
    """
    :param path: a model zip, ``.zip`` may be left out (as SB3's ``load`` allows)
    :param option: the option that gave it, for the message
    :return: the path of the file
    :raises ValueError: when there is no such file
    """
    path = Path(path)
    if not path.is_file() and Path(f"{path}.zip").is_file():
        path = Path(f"{path}.zip")
    if not path.is_file():
        raise ValueError(f"Invalid {option} {str(path)!r}: no such file")
    return path


def check_saved_by(path: str | Path, algo: str, algo_class: type) -> None:
    """
    Check that a model zip was saved by ``--algo``'s algorithm, from its plain-JSON fields (nothing un-pickled).

    :param path: the zip (an absent file or an unknown policy class is left to the loader)
    :param algo: the ``--algo`` name
    :param algo_class: its class
    :raises ValueError: naming both algorithms when the zip's policy is another algorithm's
    """
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import UnsafeFileError, policy_classes, read_data, saved_class

    if not Path(path).is_file():
        return
    entry = read_data(path).get("policy_class")
    savers = []
    for name, cls in {**ALGOS, algo: algo_class}.items():
        with suppress(UnsafeFileError):
            saved_class(Path(path), "policy_class", entry, policy_classes(cls))
            savers.append(name)
    if savers and algo not in savers:
        by = " or ".join(f"{ALGOS[name].__name__} (--algo {name})" for name in savers)
        raise ValueError(f"{str(path)!r} was saved by {by}, not by {algo_class.__name__} (--algo {algo})")


def check_trained_agent(algo: str | None, trained_agent: str | None) -> None:
    """The zoo's ``train -i/--trained-agent`` check, naming the file: a ``.zip`` that exists, of ``--algo``."""
    from rl_zoo3.utils import ALGOS

    if not trained_agent:
        return
    if not trained_agent.endswith(".zip") or not Path(trained_agent).is_file():
        raise ValueError(f"Invalid -i/--trained-agent {trained_agent!r}: expected an existing .zip file "
                         f"({'no such file' if trained_agent.endswith('.zip') else 'not a .zip'})")  # fmt: skip
    if algo in ALGOS:
        check_saved_by(trained_agent, algo, ALGOS[algo])


def check_dataset_id(dataset_id: str, option: str = "--dataset-id") -> None:
    """:raises ValueError: unless ``dataset_id`` is a Minari id with its version, ``(namespace/)name-vN``"""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(dataset_id)
    if match is None or match.group("version") is None:
        # (Minari's own parse_dataset_id fails on a missing version with a TypeError)
        why = "its version -vN is missing" if match is not None else "not of that form (a namespace has 2+ characters)"
        raise ValueError(f"Invalid {option} {dataset_id!r}: expected a Minari dataset id (namespace/)name-vN, "
                         f"e.g. cartpole/dqn-v0; {why}")  # fmt: skip


@contextmanager
def checked_loading(algo: str | None, argv: list[str]) -> Iterator[list[str]]:
    """
    Load the zip of the zoo's enjoy / record_video checked: saved by ``--algo``'s algorithm, with
    ``sb3_course.safe_load`` unless our ``--trust-pickle`` is given (removed from the zoo's arguments, which this
    gives), and for our off-policy algorithms with ``buffer_size=1``, as the zoo does for its own hard-coded
    ``off_policy_algos``.

    :param algo: the ``--algo``
    :param argv: the zoo enjoy / record_video arguments
    """
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import UnsafeFileError, safe_load

    zoo_argv = [arg for arg in argv if arg != "--trust-pickle"]
    if algo not in ALGOS:
        yield zoo_argv
        return
    algo_class, trust = ALGOS[algo], zoo_argv != argv
    small_buffer = {"buffer_size": 1} if algo in OFF_POLICY else {}

    class _CheckedLoad(algo_class):  # type: ignore[misc,valid-type]
        @classmethod
        def load(cls, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None, **kwargs: Any) -> Any:
            check_saved_by(path, str(algo), algo_class)
            kwargs = {**small_buffer, **kwargs}
            if trust:
                return algo_class.load(path, env, device, custom_objects, **kwargs)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".* only as a pickle")  # train_freq...: it only acts
                return safe_load(path, env, device, algo_class, custom_objects, **kwargs)

    ALGOS[algo] = _CheckedLoad
    try:
        yield zoo_argv
    except UnsafeFileError as error:
        raise UnsafeFileError(f"{error} (--trust-pickle to un-pickle it)") from error
    finally:
        ALGOS[algo] = algo_class
