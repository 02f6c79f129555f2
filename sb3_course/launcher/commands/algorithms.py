"""
``sb3-course algorithms``: every algorithm ``--algo`` takes, the zoo's stock ones, ours and each installed plugin's,
with where it comes from (``zoo``, ``sb3-course VERSION``, ``DISTRIBUTION VERSION``), and with ``--env ENV`` whether
its hyperparameter file has an entry for that env. A plugin that fails to import or whose name clashes is listed as
broken, with why. It reads the distributions' metadata and the yml files, and imports each plugin's entry point (ours
import no torch), not an algorithm class named as a string: it takes well under a second.
"""

import argparse
import importlib.util
from pathlib import Path

import yaml

from sb3_course.launcher import registry

HELP = "list the algorithms of --algo (the zoo's, sb3-course's, each installed plugin's) and their yml entries for --env"


def _zoo_conf_file(algo: str) -> Path | None:
    """:return: the zoo's ``rl_zoo3/hyperparams/<algo>.yml``, found without importing the zoo (None: not installed)"""
    spec = importlib.util.find_spec("rl_zoo3")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))) / "hyperparams" / f"{algo}.yml"


def entry_for(conf_file: Path | None, env: str) -> str:
    """
    :param conf_file: a hyperparameter file (None: the algorithm ships none)
    :param env: an env id
    :return: whether the file has an entry for ``env``: ``"yes"``, ``"default entry"``, ``"no"``, or why it cannot say
    """
    if conf_file is None:
        return "no file (train needs --conf-file)"
    try:
        entries = yaml.safe_load(conf_file.read_text())
    except (OSError, yaml.YAMLError) as error:
        return f"unreadable {conf_file} ({type(error).__name__})"
    if not isinstance(entries, dict):
        return f"unreadable {conf_file} (not a mapping)"
    return "yes" if env in entries else "default entry" if "default" in entries else "no"


def rows(env: str | None) -> list[tuple[str, str, str]]:
    """:return: ``(name, source, note)`` of every algorithm; the note says its entry for ``env``, or why it is broken"""
    from importlib import metadata

    try:
        zoo = f"zoo ({registry.ZOO_DISTRIBUTION} {metadata.version(registry.ZOO_DISTRIBUTION)})"
    except metadata.PackageNotFoundError:
        zoo = "zoo (not installed)"
    found = [(name, zoo, "" if env is None else entry_for(_zoo_conf_file(name), env)) for name in registry.STOCK_ALGOS]
    for name in registry.plugin_names():
        listed = registry.listing(name)
        plugin = listed["plugin"]
        if plugin is None:
            note = f"BROKEN: {listed['error']}"
        elif env is None:
            note = ""
        else:
            try:
                note = entry_for(plugin.conf_file(), env)
            except (ImportError, ValueError) as error:  # its package is missing
                note = f"BROKEN: its hyperparams {plugin.hyperparams!r}: {type(error).__name__}: {error}"
        found.append((name, listed["source"], note))
    return found


def run(prog: str, argv: list[str]) -> None:
    """List the algorithms ``--algo`` takes, with where each comes from; with ``--env``, whether it has hyperparameters."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", help="also say whether each algorithm's hyperparameter file has an entry for ENV")
    args = parser.parse_args(argv)
    table = [("algorithm", "source", "" if args.env is None else f"hyperparameters for {args.env}"), *rows(args.env)]
    widths = [max(len(row[column]) for row in table) for column in range(2)]
    for name, source, note in table:
        print(f"{name:<{widths[0]}}  {source:<{widths[1]}}  {note}".rstrip())
    print("(also: --algo package.module:Class, a class importable here, with --conf-file; see docs/plugins.md)")
