"""
``sb3-course`` (also ``python -m sb3_course``): rl-zoo3's launcher with our algorithms registered.

The zoo's commands take the zoo's own arguments and run the zoo's own code (:mod:`sb3_course.launcher.commands.zoo_commands`);
each command we add is a module of :mod:`sb3_course.launcher.commands`, holding its argparse code. The inputs are checked
before the zoo makes an env (``launcher.checks``, ``options``, ``files``), and a user error is one line, exit status 2
(``launcher.errors``). Nothing is imported from torch or the zoo before a command runs, nor by our own commands before
their arguments are parsed: ``sb3-course --help`` and ``sb3-course compare --help`` print at once (tests/test_startup.py).
To add a subcommand, write a module with ``HELP`` and ``run(prog, argv)`` and add one line to ``COMMANDS``.
"""

import argparse
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sb3_course.launcher import registry
from sb3_course.launcher.commands import (
    algorithms,
    collect,
    compare,
    convert_buffer,
    evaluate_offline,
    plot_values,
    zoo_commands,
)
from sb3_course.launcher.errors import TRACEBACK_OPTION, one_line_usage_errors, pop_traceback, reported_errors
from sb3_course.launcher.options import checked_options


@dataclass(frozen=True)
class Command:
    """
    One ``sb3-course`` subcommand.

    :param run: called as ``run(prog, argv)`` with ``prog`` like ``"sb3-course train"`` and the arguments after the name
    :param help: one-line description for ``sb3-course --help``
    """

    run: Callable[[str, list[str]], None]
    help: str


COMMANDS: dict[str, Command] = {
    "train": Command(
        zoo_commands.run_train,
        "train an agent (rl_zoo3.train, by default with the plugin's hyperparameters for a plugin's algorithm, ours: "
        "hyperparams/<algo>.yml; -optimize also takes --seeds-per-trial K)",
    ),
    "enjoy": Command(
        zoo_commands.run_enjoy,
        "run a trained agent (rl_zoo3.enjoy; its zip loaded un-pickling nothing, unless --trust-pickle)",
    ),
    "record-video": Command(
        zoo_commands.run_record_video, "record a video of a trained agent (rl_zoo3.record_video, --trust-pickle too)"
    ),
    "plot-train": Command(
        zoo_commands.run_plot_train, "plot training curves (rl_zoo3.plots.plot_train, plus -o/--output FILE to save)"
    ),
    "all-plots": Command(zoo_commands.run_all_plots, "plot evaluation results and print a table (rl_zoo3.plots.all_plots)"),
    "plot-from-file": Command(
        zoo_commands.run_plot_from_file,
        "plot post-processed results (rl_zoo3.plots.plot_from_file; its pickles read safely unless --trust-pickle)",
    ),
    "algorithms": Command(algorithms.run, algorithms.HELP),
    "collect": Command(collect.run, collect.HELP),
    "convert-buffer": Command(convert_buffer.run, convert_buffer.HELP),
    "compare": Command(compare.run, compare.HELP),
    "evaluate-offline": Command(evaluate_offline.run, evaluate_offline.HELP),
    "plot-values": Command(plot_values.run, plot_values.HELP),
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
        description="rl-zoo3's launcher with the algorithms of the installed plugins registered (entry points "
        f"sb3_course.algorithms: {', '.join(registry.plugin_names()) or 'none installed'}; `{prog} algorithms` lists them "
        f"all). Each command takes the zoo's own arguments: see `{prog} COMMAND --help`.\n"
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
    # a user error: one line on stderr, exit status 2 (see sb3_course.launcher.errors); --traceback shows its traceback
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
        # (each command registers the plugins' algorithms with the zoo itself: ours once their --help is past)
        with reported_errors(f"{prog} {name}", show_traceback), checked_options(name):
            COMMANDS[name].run(f"{prog} {name}", args[1:])
