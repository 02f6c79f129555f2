"""
How ``sb3-course`` reports a user's mistake: one line ``sb3-course COMMAND: error: MESSAGE`` on stderr and exit
status 2, as argparse does, instead of a traceback; ``--traceback`` (anywhere on the command line) shows the traceback.

A user error is an exception of :data:`USER_ERRORS`, what a bad command line, file or hyperparameter raises:

- ``ValueError``: the launcher's checks (:mod:`sb3_course.launcher.checks`: hyperparameter keys and values, the conf file,
  model zips, dataset ids), the algorithms', callbacks' and wrappers' own checks (``NonFiniteError`` too), safe
  loading's ``UnsafeFileError``, Minari's malformed or missing dataset ids, the zoo's unknown env id, SB3's unknown
  policy name;
- ``OSError`` naming a file (``FileNotFoundError``, ``IsADirectoryError``, ``PermissionError``): a missing or
  unreadable model, dataset, buffer or conf file;
- ``yaml.YAMLError``: a conf file that is not YAML;
- gymnasium's errors for an env that cannot be made as named: unregistered, deprecated, of a package not installed,
  without the render mode asked for;
- ``AssertionError``: how SB3 and the zoo refuse unsupported spaces and bad arguments (the message says where).

Anything else is a bug and keeps its traceback: ``KeyError`` and ``TypeError`` in particular, which an unknown
hyperparameter key no longer reaches (:mod:`sb3_course.launcher.checks` rejects it first, listing the valid keys).
argparse's errors (an unknown option, a bad choice, a ``-params`` value that is not a Python expression) come out as
the same single line, without the usage text (``--help`` prints it).
"""

import argparse
import sys
import traceback
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import yaml
from gymnasium import error as gym_error

from sb3_course.launcher.zoo import patched

TRACEBACK_OPTION = "--traceback"

USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    OSError,  # only with a file name, see is_user_error
    yaml.YAMLError,
    gym_error.UnregisteredEnv,
    gym_error.DeprecatedEnv,
    gym_error.DependencyNotInstalled,
    gym_error.UnsupportedMode,
    AssertionError,
)


def pop_traceback(argv: Sequence[str]) -> tuple[bool, list[str]]:
    """
    Remove our ``--traceback`` from the arguments, before the zoo parses them.

    :param argv: the command line arguments
    :return: whether it was given, and the other arguments
    """
    rest = [arg for arg in argv if arg != TRACEBACK_OPTION]
    return len(rest) != len(argv), rest


def pop_option(argv: list[str], names: Sequence[str]) -> tuple[str | None, list[str]]:
    """
    Remove ``NAME VALUE`` / ``NAME=VALUE`` (last occurrence wins) from ``argv``.

    :param argv: arguments
    :param names: option spellings, e.g. ``("-o", "--output")``
    :return: the value (None if absent) and the remaining arguments
    """
    value, rest, i = None, [], 0
    while i < len(argv):
        arg = argv[i]
        if arg in names and i + 1 < len(argv):
            value = argv[i + 1]
            i += 2
            continue
        prefix = next((name for name in names if arg.startswith(f"{name}=")), None)
        if prefix is not None:
            value = arg[len(prefix) + 1 :]
        else:
            rest.append(arg)
        i += 1
    return value, rest


def is_user_error(error: BaseException) -> bool:
    """:return: whether ``error`` is a user's mistake (see the module docstring), not a bug"""
    if isinstance(error, OSError) and not isinstance(error, ValueError):
        return error.filename is not None
    return isinstance(error, USER_ERRORS)


def one_line(text: str) -> str:
    """:return: ``text`` on one line, its lines joined with ``; `` (YAML's errors span several)"""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def error_message(error: BaseException) -> str:
    """:return: the one-line message of a user error"""
    if isinstance(error, OSError) and error.filename is not None:
        return f"{error.strerror or type(error).__name__}: {str(error.filename)!r}"
    message = one_line(str(error)) or type(error).__name__
    if isinstance(error, AssertionError) and not isinstance(error, ValueError):
        frames = traceback.extract_tb(error.__traceback__)
        if frames:
            where = Path(frames[-1].filename)
            message += f" (assertion in {where.parent.name}/{where.name}:{frames[-1].lineno}; {TRACEBACK_OPTION} shows it)"
    return message


def usage_error(prog: str, message: str) -> NoReturn:
    """Exit as argparse does on a usage error: one line ``PROG: error: MESSAGE`` on stderr, exit status 2."""
    print(f"{prog}: error: {one_line(message)}", file=sys.stderr)
    sys.exit(2)


def _argparse_error(self: argparse.ArgumentParser, message: str) -> NoReturn:
    # argparse's own error() without the usage lines above it
    usage_error(self.prog, message)


@contextmanager
def one_line_usage_errors() -> Iterator[None]:
    """Make every argparse parser (ours and the zoo's) report its errors in one line, without the usage text."""
    with patched(argparse.ArgumentParser, "error", _argparse_error):
        yield


def _store_dict(
    self: argparse.Action,
    parser: argparse.ArgumentParser,
    namespace: argparse.Namespace,
    values: Any,
    option_string: str | None = None,
) -> None:
    """``rl_zoo3.utils.StoreDict`` (``-params KEY:VALUE ...``), a usage error naming the argument when a value fails."""
    import rl_zoo3.utils

    arguments = {}
    for argument in values:
        key, _, value = argument.partition(":")
        try:
            # evaluated as the zoo does, in its module (where register_with_zoo puts our names)
            arguments[key] = eval(value, vars(rl_zoo3.utils))
        except Exception as error:
            parser.error(
                f"argument {option_string}: invalid {argument!r} ({type(error).__name__}: {one_line(str(error))}): "
                f"expected KEY:VALUE with a Python value, e.g. {key}:0.99 or {key}:\"'text'\" for a string"
            )
    setattr(namespace, self.dest, arguments)


@contextmanager
def checked_params() -> Iterator[None]:
    """Make the zoo's ``-params KEY:VALUE`` (``rl_zoo3.utils.StoreDict``) report a value that fails as a usage error."""
    from rl_zoo3.utils import StoreDict

    with patched(StoreDict, "__call__", _store_dict):
        yield


@contextmanager
def reported_errors(prog: str, show_traceback: bool = False) -> Iterator[None]:
    """
    Report a user error raised inside as one line and exit with status 2; any other exception goes through.

    :param prog: program name of the message, e.g. ``"sb3-course train"``
    :param show_traceback: let every exception through (``--traceback``)
    """
    try:
        yield
    except Exception as error:
        if show_traceback or not is_user_error(error):
            raise
        usage_error(prog, error_message(error))
