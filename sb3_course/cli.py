"""
``sb3-course`` (also ``python -m sb3_course``): rl-zoo3's launcher with our algorithms registered.

Each subcommand takes the zoo's own arguments and runs the zoo's own code, e.g.
``sb3-course train --algo reinforce --env CartPole-v1`` is ``python -m rl_zoo3.train ...`` plus our algorithms,
with ``--conf-file`` defaulting to our ``hyperparams/<algo>.yml`` for our algorithms. The inputs are checked before
the zoo makes an env (sb3_course.cli_checks, cli_options, cli_files), and a user error is one line, exit status 2
(sb3_course.cli_errors).
To add a subcommand, write a ``run(prog, argv)`` function and add one line to ``COMMANDS``.
"""

import argparse
import os
import runpy
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Any, NoReturn

from sb3_course.cli_checks import checked_hyperparameters
from sb3_course.cli_errors import (
    TRACEBACK_OPTION,
    one_line_usage_errors,
    pop_option,
    pop_traceback,
    reported_errors,
    usage_error,
)
from sb3_course.cli_files import check_dataset_id, check_saved_by, check_trained_agent, checked_loading, model_file
from sb3_course.cli_options import checked_options
from sb3_course.eval_limit import bounded_evaluation
from sb3_course.zoo import OFF_POLICY, OUR_ALGOS, default_conf_file, patched, register_with_zoo


@dataclass(frozen=True)
class Command:
    """
    One ``sb3-course`` subcommand.

    :param run: called as ``run(prog, argv)`` with ``prog`` like ``"sb3-course train"`` and the arguments after the name
    :param help: one-line description for ``sb3-course --help``
    """

    run: Callable[[str, list[str]], None]
    help: str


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


def _with_default_conf(argv: list[str]) -> list[str]:
    """
    Prepend ``--conf-file <our hyperparams/<algo>.yml>`` for our algorithms when the user gave none.

    :param argv: the zoo train arguments
    :return: the arguments to pass to the zoo
    """
    args = _peek_args(argv)
    if args.algo in OUR_ALGOS and args.conf_file is None:
        return ["--conf-file", str(default_conf_file(args.algo)), *argv]
    return argv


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
    """Our ``--allow-pickle`` (FQI reads a ``.pkl`` dataset, un-pickling it) as ``allow_pickle:True`` in ``-params``."""
    if "--allow-pickle" not in argv:
        return argv
    if _peek_args(argv).algo != "fqi":
        usage_error(prog, "argument --allow-pickle: only --algo fqi reads a .pkl dataset")
    argv = [arg for arg in argv if arg != "--allow-pickle"]
    # after the last -params (the one argparse keeps), else a new one
    at = max((i + 1 for i, arg in enumerate(argv) if arg in ("-params", "--hyperparams")), default=None)
    return [*argv, "--hyperparams", "allow_pickle:True"] if at is None else [*argv[:at], "allow_pickle:True", *argv[at:]]


def _train(prog: str, argv: list[str]) -> None:
    from rl_zoo3.train import train

    from sb3_course.resume import safe_training
    from sb3_course.tuning import TuningOptionError, tuning_experiments

    # Our addition for -optimize: `--seeds-per-trial K` (see sb3_course.tuning)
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


def _enjoy(prog: str, argv: list[str]) -> None:
    from rl_zoo3.enjoy import enjoy

    with bounded_evaluation(prog, argv) as argv, checked_loading(_peek_args(argv).algo, argv) as argv, _zoo_argv(prog, argv):
        enjoy()


def _record_video(prog: str, argv: list[str]) -> None:
    # rl_zoo3.record_video is a script (all its code is under `if __name__ == "__main__"`)
    with bounded_evaluation(prog, argv) as argv, checked_loading(_peek_args(argv).algo, argv) as argv, _zoo_argv(prog, argv):
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


def _plot_train(prog: str, argv: list[str]) -> None:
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


def _all_plots(prog: str, argv: list[str]) -> None:
    # the zoo's, right with one run and with one evaluation episode (sb3_course.plots)
    from sb3_course.plots import all_plots

    with _zoo_argv(prog, argv):
        all_plots()


def _plot_from_file(prog: str, argv: list[str]) -> None:
    # the zoo's, which also plots a single run, its pickles read safely unless --trust-pickle (sb3_course.plots)
    from sb3_course.plots import plot_from_file

    zoo_argv = [arg for arg in argv if arg != "--trust-pickle"]
    with _zoo_argv(prog, zoo_argv):
        plot_from_file(trust_pickle=zoo_argv != argv)


def _collect(prog: str, argv: list[str]) -> None:
    """Record a local Minari dataset with a saved model (any zoo algorithm) or uniform random actions."""
    parser = argparse.ArgumentParser(prog=prog, description=_collect.__doc__)
    parser.add_argument("--env", required=True, help="environment ID")
    policy = parser.add_mutually_exclusive_group(required=True)
    policy.add_argument("--random", action="store_true", help="uniform random actions")
    policy.add_argument("--model", help="path of a saved model (.zip) to run greedily")
    parser.add_argument("--algo", help="algorithm of --model (any name of `sb3-course train --algo`)")
    parser.add_argument("--n-steps", type=int, required=True, help="number of transitions to record")
    parser.add_argument("--dataset-id", required=True, help="Minari dataset id, namespace/name-vN (e.g. cartpole/dqn-v0)")
    parser.add_argument("--epsilon", type=float, default=0.0, help="probability of a random action instead of the model's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--trust-pickle", action="store_true", help="load --model with the zoo's load, which un-pickles it")
    args = parser.parse_args(argv)
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import UnsafeFileError, safe_load
    from sb3_course.offline.collect import collect_dataset

    model = None
    if args.model is not None:
        if args.algo not in ALGOS:
            parser.error(f"--model needs --algo, one of: {', '.join(sorted(ALGOS))} (got {args.algo!r})")
        path = model_file(args.model, "--model")
        check_saved_by(path, args.algo, ALGOS[args.algo])
        small_buffer: dict[str, Any] = {"buffer_size": 1} if args.algo in OFF_POLICY else {}
        try:
            load = ALGOS[args.algo].load if args.trust_pickle else partial(safe_load, algo=ALGOS[args.algo])
            model = load(path, device=args.device, **small_buffer)
        except UnsafeFileError as error:
            parser.error(f"{error} (--trust-pickle to un-pickle it)")
    check_dataset_id(args.dataset_id)
    dataset = collect_dataset(args.env, args.dataset_id, args.n_steps, model=model, epsilon=args.epsilon, seed=args.seed)
    print(f"Recorded {dataset.total_steps} steps in {dataset.total_episodes} episodes as Minari dataset {args.dataset_id!r}")


def _convert_buffer(prog: str, argv: list[str]) -> None:
    from sb3_course.offline.convert import main

    main(prog, argv)


def _compare(prog: str, argv: list[str]) -> None:
    from sb3_course.compare.cli import main

    main(prog, argv)


def _evaluate_offline(prog: str, argv: list[str]) -> None:
    from sb3_course.offline.evaluate import main

    main(prog, argv)


COMMANDS: dict[str, Command] = {
    "train": Command(
        _train,
        "train an agent (rl_zoo3.train, our hyperparams/<algo>.yml by default for our algorithms; "
        "-optimize also takes --seeds-per-trial K)",
    ),
    "enjoy": Command(_enjoy, "run a trained agent (rl_zoo3.enjoy; its zip loaded un-pickling nothing, unless --trust-pickle)"),
    "record-video": Command(_record_video, "record a video of a trained agent (rl_zoo3.record_video, --trust-pickle too)"),
    "plot-train": Command(_plot_train, "plot training curves (rl_zoo3.plots.plot_train, plus -o/--output FILE to save)"),
    "all-plots": Command(_all_plots, "plot evaluation results and print a table (rl_zoo3.plots.all_plots)"),
    "plot-from-file": Command(
        _plot_from_file,
        "plot post-processed results (rl_zoo3.plots.plot_from_file; its pickles read safely unless --trust-pickle)",
    ),
    "collect": Command(_collect, "record a local Minari dataset with a saved model or random actions (for offline FQI)"),
    "convert-buffer": Command(_convert_buffer, "turn a replay buffer .pkl you trust into a Minari dataset (un-pickles it)"),
    "compare": Command(_compare, "train algorithms over seeds and envs, report IQMs with bootstrap CIs (rliable)"),
    "evaluate-offline": Command(_evaluate_offline, "rank saved models by Fitted Q Evaluation of a dataset (sb3_course.FQE)"),
}


def _use_headless_matplotlib() -> None:
    # Without a display, use the non-interactive Agg backend, unless the user chose a backend
    if "MPLBACKEND" in os.environ or not sys.platform.startswith("linux"):
        return
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["MPLBACKEND"] = "Agg"
        # plt.show() has nothing to show then, and says so
        warnings.filterwarnings("ignore", message=".*non-interactive, and thus cannot be shown", category=UserWarning)


def _top_parser(prog: str) -> argparse.ArgumentParser:
    """
    :param prog: program name
    :return: the parser used for ``--help`` and for unknown subcommands
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description="rl-zoo3's launcher with the sb3-course algorithms registered "
        f"(ours: {', '.join(OUR_ALGOS)}). Each command takes the zoo's own arguments: see `{prog} COMMAND --help`.\n"
        f"A user error prints one line and exits with status 2: add {TRACEBACK_OPTION} anywhere to see its traceback.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name, command in COMMANDS.items():
        subparsers.add_parser(name, help=command.help, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """
    Entry point of ``sb3-course`` and ``python -m sb3_course``.

    :param argv: command line arguments without the program name (default: ``sys.argv[1:]``)
    """
    prog = "sb3-course"
    # a user error: one line on stderr, exit status 2 (see sb3_course.cli_errors); --traceback shows its traceback
    show_traceback, args = pop_traceback(sys.argv[1:] if argv is None else argv)
    parser = _top_parser(prog)
    if not args or args[0] in ("-h", "--help"):
        parser.print_help()
        if not args:
            parser.exit(2)
        return
    # Also accept the zoo's spellings (plot_train, all_plots, ...)
    name = args[0].replace("_", "-")
    with one_line_usage_errors():
        if name not in COMMANDS:
            parser.error(f"unknown command {args[0]!r}, choose from: {', '.join(COMMANDS)}")
        _use_headless_matplotlib()
        register_with_zoo()
        with reported_errors(f"{prog} {name}", show_traceback), checked_hyperparameters(), checked_options(name):
            COMMANDS[name].run(f"{prog} {name}", args[1:])
