"""
The zoo's options that it uses as they are, checked right after its parser (or ours) has read them, so that an
out-of-range number, a bad ``--device``, unknown ``--env-kwargs`` or a missing package is one line
(:mod:`sb3_course.launcher.errors`) before any env is made.
"""

import argparse
import importlib.util
import inspect
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from difflib import get_close_matches
from typing import Any

from sb3_course.launcher.checks import importable
from sb3_course.launcher.zoo import patched


def _positive(value: int) -> bool:
    return value >= 1


_THREADS = ("an integer >= 1, or -1 for PyTorch's default", lambda value: value >= 1 or value == -1)
_SEED = ("an integer in [0, 2**32 - 1]", lambda value: 0 <= value < 2**32)
# The zoo's numeric options that it takes as they are (an out-of-range value crashes deep inside, or is silently
# read as another one): for each command, what is accepted and its test on the parsed value
ZOO_OPTIONS: dict[str, dict[str, tuple[str, Callable[[Any], bool]]]] = {
    "train": {
        "n_timesteps": ("an integer >= 1 (-1, the default: the entry's n_timesteps)", lambda value: value >= 1 or value == -1),
        "seed": ("an integer in [0, 2**32 - 1], or < 0 for a random one", lambda value: value < 2**32),
        "num_threads": _THREADS,
        "eval_episodes": ("an integer >= 1", _positive),
        "n_eval_envs": ("an integer >= 1", _positive),
        "log_interval": (
            "an integer >= 1, -1 (the algorithm's default) or -2 (no logging)",
            lambda value: value >= 1 or value in (-1, -2),
        ),
        "n_trials": ("an integer >= 1", _positive),
        "max_total_trials": ("an integer >= 1", _positive),
        "n_jobs": ("an integer >= 1, or -1 for one per CPU", lambda value: value >= 1 or value == -1),
        "n_startup_trials": ("an integer >= 0", lambda value: value >= 0),
        "n_evaluations": ("an integer >= 1", _positive),
    },
    "enjoy": {
        "n_timesteps": ("an integer >= 1", _positive),
        "seed": _SEED,
        "num_threads": _THREADS,
        "n_envs": ("an integer >= 1", _positive),
        "exp_id": ("an integer >= -1 (0: the latest run, -1: the folder itself, N: run N)", lambda value: value >= -1),
    },
    "record-video": {
        "n_timesteps": ("an integer >= 1", _positive),
        "seed": _SEED,
        "n_envs": ("an integer >= 1", _positive),
        "exp_id": ("an integer >= -1 (0: the latest run, -1: the folder itself, N: run N)", lambda value: value >= -1),
    },
}


def check_env_kwargs(env_id: str, env_kwargs: dict[str, Any], option: str) -> None:
    """
    :param env_id: the ``--env`` (an id not registered is left to the zoo, which names the closest one)
    :param env_kwargs: the keyword arguments the env will be made with
    :param option: the option that gave them, for the message
    :raises ValueError: naming the keys that neither the env's constructor nor ``gymnasium.make`` takes
    """
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    try:
        spec = gym.spec(env_id)
        creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
        parameters = inspect.signature(creator).parameters  # type: ignore[arg-type]
    except (gym.error.Error, ImportError, AttributeError, TypeError, ValueError):
        return  # an env the zoo will report itself, or a creator without a signature
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
        return
    make_parameters = inspect.signature(gym.make).parameters
    valid = sorted({*parameters, *make_parameters} - {"self", "id", "kwargs"})
    unknown = [name for name in env_kwargs if name not in valid]
    if unknown:
        close = [match[0] for name in unknown if (match := get_close_matches(str(name), valid, 1))]
        hint = f"did you mean {' or '.join(map(repr, close))}? " if close else ""
        raise ValueError(f"Invalid {option} {', '.join(map(repr, unknown))} for {env_id}: {hint}it takes {', '.join(valid)}")


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace, command: str) -> None:
    """
    Check the zoo's parsed arguments of ``command`` that it uses as they are: the numbers of :data:`ZOO_OPTIONS`,
    ``--device``, the keys of ``--env-kwargs`` / ``--eval-env-kwargs``, the modules of ``--gym-packages``, the packages
    ``--track`` and ``--sampler auto`` need.

    :param parser: the zoo's parser, which reports the error (one line, see sb3_course.launcher.errors)
    :param args: what it parsed
    :param command: the ``sb3-course`` command (the numbers are checked for train, enjoy and record-video)
    """
    options = {dest: "/".join(action.option_strings) for action in parser._actions for dest in [action.dest]}
    for dest, (accepted, test) in ZOO_OPTIONS.get(command, {}).items():
        value = getattr(args, dest, None)
        if dest in options and value is not None and not test(value):  # (None: an option not given, without default)
            parser.error(f"argument {options[dest]}: invalid value {value!r}: expected {accepted}")
    device = getattr(args, "device", "auto")
    if isinstance(device, str) and device != "auto":
        import torch as th  # (only here: a command without --device, e.g. `sb3-course algorithms`, imports no torch)

        try:
            th.device(device)
        except RuntimeError:
            parser.error(
                f"argument --device: invalid value {device!r}: expected auto, cpu, cuda, cuda:N, mps or another torch device"
            )
    env_id = str(getattr(getattr(args, "env", None), "gym_id", getattr(args, "env", "")))
    for dest in ("env_kwargs", "eval_env_kwargs"):
        if getattr(args, dest, None):
            try:
                check_env_kwargs(env_id, getattr(args, dest), options[dest])
            except ValueError as error:
                parser.error(str(error))
    for name in getattr(args, "gym_packages", None) or []:
        if not importable(name):
            parser.error(f"argument --gym-packages: no module {name!r} to import (the package that registers the env)")
    if getattr(args, "track", False) and importlib.util.find_spec("wandb") is None:
        parser.error("argument --track: needs Weights & Biases (pip install wandb)")
    auto_sampler = getattr(args, "optimize_hyperparameters", False) and getattr(args, "sampler", None) == "auto"
    if auto_sampler and importlib.util.find_spec("optunahub") is None:
        parser.error(
            "argument --sampler: 'auto' needs optunahub (pip install optunahub; it downloads OptunaHub's "
            "AutoSampler): or use tpe or random"
        )


@contextmanager
def checked_options(command: str) -> Iterator[None]:
    """
    Make the parser of ``command`` (the zoo's script's for train / enjoy / record-video, ours for the others: the one
    named ``sb3-course COMMAND``) check what it parsed (:func:`check_options`) before the command uses it.

    :param command: the ``sb3-course`` command
    """
    parse_known_args = argparse.ArgumentParser.parse_known_args

    def parse_checked(self: argparse.ArgumentParser, args: Any = None, namespace: Any = None) -> Any:
        parsed, rest = parse_known_args(self, args, namespace)
        if self.prog == f"sb3-course {command}":  # (not the launcher's peeks at a few options)
            check_options(self, parsed, command)
        return parsed, rest

    # (parse_args calls it)
    with patched(argparse.ArgumentParser, "parse_known_args", parse_checked):
        yield
