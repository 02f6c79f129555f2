"""
The zoo's own commands, ``train``, ``enjoy``, ``record-video``, ``plot-train``, ``all-plots`` and ``plot-from-file``:
each takes the zoo's arguments and runs the zoo's code, e.g. ``sb3-course train --algo reinforce --env CartPole-v1`` is
``python -m rl_zoo3.train ...`` plus the algorithms of the installed plugins (ours among them), with ``--conf-file``
defaulting to the plugin's hyperparameter file (ours: ``hyperparams/<algo>.yml``). Each runs :func:`in_the_zoo`: the
plugins registered, an ad hoc ``--algo package.module:Class`` too, ``-params`` and the hyperparameters checked as the
zoo reads them.
"""

import argparse
import functools
import inspect
import runpy
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NoReturn

from sb3_course.launcher import registry
from sb3_course.launcher.checks import checked_hyperparameters
from sb3_course.launcher.errors import checked_params, pop_option, usage_error
from sb3_course.launcher.files import check_trained_agent, checked_loading
from sb3_course.launcher.zoo import patched, register_with_zoo

ZooCommand = Callable[[str, list[str]], None]


def in_the_zoo(*algo_options: str, many: bool = False) -> Callable[[ZooCommand], ZooCommand]:
    """
    A zoo command ``run(prog, argv)`` with the plugins registered in the zoo's tables (and the algorithm it names,
    an ad hoc one under its :func:`~sb3_course.launcher.registry.zoo_name`), its ``-params`` values and
    hyperparameters checked (one line for a mistake, :mod:`sb3_course.launcher.errors`).

    :param algo_options: the spellings of the command's option that names the algorithm (none: it names none)
    :param many: whether that option takes several names (``all-plots --algos``)
    """

    def decorator(run: ZooCommand) -> ZooCommand:
        @functools.wraps(run)
        def run_in_the_zoo(prog: str, argv: list[str]) -> None:
            argv, algos = _zoo_names(argv, algo_options, many) if algo_options else (argv, [])
            register_with_zoo(*algos)
            with checked_params(), checked_hyperparameters():
                run(prog, argv)

        return run_in_the_zoo

    return decorator


class _PreParseError(Exception):
    pass


class _QuietParser(argparse.ArgumentParser):
    # Raises instead of printing: the zoo's parser reports the real error afterwards
    def error(self, message: str) -> NoReturn:
        raise _PreParseError(message)


def _peek_args(argv: Sequence[str]) -> argparse.Namespace:
    """
    Read ``--algo``, ``--conf-file`` and ``-i`` from the zoo arguments without consuming them.

    :param argv: the arguments given to the zoo
    :return: namespace with ``algo``, ``conf_file`` and ``trained_agent`` (None when absent or unparsable)
    """
    parser = _QuietParser(add_help=False)
    parser.add_argument("--algo", type=str, default=None)
    parser.add_argument("-conf", "--conf-file", type=str, default=None)
    parser.add_argument("-i", "--trained-agent", type=str, default=None)
    try:
        args, _ = parser.parse_known_args(list(argv))
    except _PreParseError:
        args = argparse.Namespace(algo=None, conf_file=None, trained_agent=None)
    return args


def _zoo_names(argv: list[str], options: Sequence[str], many: bool) -> tuple[list[str], list[str]]:
    """
    The algorithms named by ``options`` in ``argv``, and ``argv`` with an ad hoc ``package.module:Class`` among them
    written as its name in the zoo's tables and folders, ``package.module.Class`` (see :mod:`~sb3_course.launcher.registry`).

    :param argv: the command's arguments
    :param options: the spellings of the option (``--algo``, or ``-a``, ``--algos``)
    :param many: whether the option takes several names
    :return: the arguments for the zoo, and the names as given
    """
    parser = _QuietParser(add_help=False)
    parser.add_argument(*options, dest="algos", nargs="+" if many else None, default=None)
    try:
        given, _ = parser.parse_known_args(list(argv))
    except _PreParseError:
        return argv, []
    names = [name for name in (given.algos if many else [given.algos]) if name] if given.algos else []
    renamed = {name: registry.zoo_name(name) for name in names if registry.zoo_name(name) != name}
    if not renamed:
        return argv, names
    zoo_argv = []
    for arg in argv:
        option, equals, value = arg.partition("=")
        if arg in renamed:
            arg = renamed[arg]
        elif equals and option.startswith("-") and value in renamed:
            arg = f"{option}={renamed[value]}"
        zoo_argv.append(arg)
    return zoo_argv, names


def _with_default_conf(argv: list[str]) -> list[str]:
    """
    Prepend ``--conf-file <the plugin's hyperparameter file>`` (ours: ``hyperparams/<algo>.yml``) for the algorithm of
    a plugin when the user gave none; the zoo's stock algorithms keep the zoo's own.

    :param argv: the zoo train arguments
    :return: the arguments to pass to the zoo
    :raises ValueError: for a plugin (or an ad hoc class) that ships no hyperparameters, without ``--conf-file``
    """
    args = _peek_args(argv)
    found = None if args.algo is None or args.conf_file is not None else registry.algorithm(args.algo)
    if found is None or found.plugin is None:
        return argv
    conf = found.plugin.conf_file()
    if conf is None:
        raise ValueError(
            f"--algo {args.algo} ships no hyperparameters ({found.source}): give --conf-file FILE.yml, in the "
            "zoo's format, e.g. {'CartPole-v1': {'policy': 'MlpPolicy', 'n_timesteps': 10000}}"
        )
    return ["--conf-file", str(conf), *argv]


def _algorithm_class(algo: str | None) -> type | None:
    """:return: the class of ``--algo algo`` (None: not an algorithm the launcher or the zoo knows)"""
    from rl_zoo3.utils import ALGOS

    found = None if algo is None else registry.algorithm(algo)
    if found is not None and found.algorithm_class is not None:
        return found.algorithm_class
    return ALGOS.get(str(algo))


@contextmanager
def _zoo_argv(prog: str, argv: list[str]) -> Iterator[None]:
    """
    Set ``sys.argv`` for a zoo parser, restore it afterwards.

    :param prog: program name shown in the zoo's usage/errors
    :param argv: the arguments
    """
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = saved


def _pop_seeds_per_trial(prog: str, argv: list[str]) -> tuple[int | None, list[str]]:
    """
    Remove our ``--seeds-per-trial K`` from the zoo train arguments (the zoo's parser does not know it).

    :param prog: program name for the error message
    :param argv: the zoo train arguments
    :return: K (None when absent) and the remaining arguments
    """
    names = ("--seeds-per-trial",)
    if argv and argv[-1] in names:
        usage_error(prog, "argument --seeds-per-trial: expected one integer K >= 1")
    value, argv = pop_option(argv, names)
    if value is None:
        return None, argv
    try:
        seeds_per_trial = int(value)
    except ValueError:
        seeds_per_trial = 0
    if seeds_per_trial < 1:
        usage_error(prog, f"argument --seeds-per-trial: expected one integer K >= 1, got {value!r}")
    return seeds_per_trial, argv


def _with_allow_pickle(prog: str, argv: list[str]) -> list[str]:
    """
    Our ``--allow-pickle`` as ``allow_pickle:True`` in ``-params``, for an algorithm that takes it (FQI reads a ``.pkl``
    dataset, un-pickling it).
    """
    if "--allow-pickle" not in argv:
        return argv
    algo = _peek_args(argv).algo
    algorithm_class = _algorithm_class(algo)
    if algorithm_class is None or "allow_pickle" not in inspect.signature(algorithm_class).parameters:
        usage_error(
            prog,
            f"argument --allow-pickle: --algo {algo} reads no .pkl dataset (no allow_pickle parameter; --algo fqi has one)",
        )
    argv = [arg for arg in argv if arg != "--allow-pickle"]
    # after the last -params (the one argparse keeps), else a new one
    at = max((i + 1 for i, arg in enumerate(argv) if arg in ("-params", "--hyperparams")), default=None)
    return [*argv, "--hyperparams", "allow_pickle:True"] if at is None else [*argv[:at], "allow_pickle:True", *argv[at:]]


@in_the_zoo("--algo")
def run_train(prog: str, argv: list[str]) -> None:
    from rl_zoo3.train import train

    from sb3_course.launcher.eval_limit import bounded_evaluation
    from sb3_course.launcher.resume import safe_training
    from sb3_course.launcher.tuning import TuningOptionError, tuning_experiments

    # Our addition for -optimize: `--seeds-per-trial K` (see sb3_course.launcher.tuning)
    seeds_per_trial, argv = _pop_seeds_per_trial(prog, _with_allow_pickle(prog, argv))
    check_trained_agent(_peek_args(argv).algo, _peek_args(argv).trained_agent)
    with (
        bounded_evaluation(prog, argv) as argv,
        safe_training(prog, argv) as argv,
        _zoo_argv(prog, _with_default_conf(argv)),
        tuning_experiments(seeds_per_trial),
    ):
        try:
            train()
        except TuningOptionError as error:
            usage_error(prog, str(error))


@in_the_zoo("--algo")
def run_enjoy(prog: str, argv: list[str]) -> None:
    from rl_zoo3.enjoy import enjoy

    from sb3_course.launcher.eval_limit import bounded_evaluation

    with bounded_evaluation(prog, argv) as argv, checked_loading(_peek_args(argv).algo, argv) as argv, _zoo_argv(prog, argv):
        enjoy()


@in_the_zoo("--algo")
def run_record_video(prog: str, argv: list[str]) -> None:
    from sb3_course.launcher.eval_limit import bounded_evaluation

    # rl_zoo3.record_video is a script (all its code is under `if __name__ == "__main__"`)
    with bounded_evaluation(prog, argv) as argv, checked_loading(_peek_args(argv).algo, argv) as argv, _zoo_argv(prog, argv):
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


@in_the_zoo("-a", "--algo")
def run_plot_train(prog: str, argv: list[str]) -> None:
    from matplotlib import pyplot as plt
    from rl_zoo3.plots import plot_train

    # Our addition: the zoo's plot_train can only plt.show(), `-o/--output FILE` also saves the figure
    output, argv = pop_option(argv, ("-o", "--output"))
    show = plt.show

    def save_then_show(*args: Any, **kwargs: Any) -> None:
        if output is not None:
            plt.gcf().savefig(output)
            print(f"Saved figure to {output}")
        show(*args, **kwargs)

    with patched(plt, "show", save_then_show), _zoo_argv(prog, argv):
        plot_train()


@in_the_zoo("-a", "--algos", many=True)
def run_all_plots(prog: str, argv: list[str]) -> None:
    # the zoo's, right with one run and with one evaluation episode (sb3_course.launcher.plots)
    from sb3_course.launcher.plots import all_plots

    with _zoo_argv(prog, argv):
        all_plots()


@in_the_zoo()
def run_plot_from_file(prog: str, argv: list[str]) -> None:
    # the zoo's, which also plots a single run, its pickles read safely unless --trust-pickle (sb3_course.launcher.plots)
    from sb3_course.launcher.plots import plot_from_file

    zoo_argv = [arg for arg in argv if arg != "--trust-pickle"]
    with _zoo_argv(prog, zoo_argv):
        plot_from_file(trust_pickle=zoo_argv != argv)
