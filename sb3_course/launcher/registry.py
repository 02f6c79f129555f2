"""
Where the launcher's algorithms come from: the zoo's stock ones (``rl_zoo3.utils.ALGOS``), every entry point of the
group ``sb3_course.algorithms`` (ours, declared in our pyproject.toml, and each installed plugin's), and ad hoc
``--algo package.module:Class`` (importable, not installed). No algorithm is special-cased: ours are plugins of the
distribution ``sb3-course`` (:mod:`sb3_course.launcher.plugins`).

Reading what is installed imports nothing (the distributions' metadata, :func:`entry_points`); a plugin is imported
when a command runs (:func:`algorithm`, :func:`installed`). A plugin that fails to import, or whose name clashes with
a stock algorithm or another plugin, is an error naming it (and both distributions) when its name is used; the
other algorithms still work, and ``sb3-course algorithms`` lists it as broken.

An ad hoc algorithm's name in the zoo's tables, and so in its log folders (``logs/<algo>/<env>_N``), is the class
path with the colon as a dot, ``package.module.Class`` (:func:`zoo_name`): a colon in a folder name is legal on Linux
but not on Windows, and read as a separator by tensorboard's ``--logdir_spec``, ``scp`` and ``PATH``-like lists. Both
spellings name the same algorithm (``pkgutil.resolve_name`` reads both), in every command.
"""

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from sb3_course.common.plugin import (
    AlgorithmPlugin,
    PluginError,
    algorithm_entry_points,
    as_plugin,
    describe,
    distribution,
    load_algorithm,
    resolve,
)

# the keys of rl_zoo3.utils.ALGOS (read here without importing the zoo; tests/test_plugins.py checks them against it)
STOCK_ALGOS = ("a2c", "ddpg", "dqn", "ppo", "sac", "td3", "ars", "crossq", "qrdqn", "tqc", "trpo", "ppo_lstm")
ZOO_DISTRIBUTION = "rl-zoo3"


@dataclass(frozen=True)
class Algorithm:
    """
    An algorithm as the launcher runs it.

    :param key: its name in the zoo's tables and log folders (``--algo`` for all but ad hoc ones, see :func:`zoo_name`)
    :param source: where it comes from: ``"zoo"``, ``"<distribution> <version>"``, ``"ad hoc"``
    :param plugin: what its plugin gives (None: a stock zoo algorithm, which the zoo knows itself)
    :param algorithm_class: its class (None: a stock zoo algorithm)
    """

    key: str
    source: str
    plugin: AlgorithmPlugin | None = None
    algorithm_class: type | None = None

    @property
    def off_policy(self) -> bool:
        """Whether the launcher loads it with ``buffer_size=1`` to only act (the zoo does so for its own)."""
        return self.plugin is not None and self.algorithm_class is not None and self.plugin.is_off_policy(self.algorithm_class)


@functools.cache
def entry_points() -> dict[str, list[metadata.EntryPoint]]:
    """:return: the installed entry points of the group ``sb3_course.algorithms`` by name (metadata only, cached)"""
    return algorithm_entry_points()


def clear_cache() -> None:
    """Forget what was read and loaded (after installing a plugin in this process)."""
    entry_points.cache_clear()
    algorithm.cache_clear()


def is_ad_hoc(name: str) -> bool:
    """:return: whether ``--algo name`` is an ad hoc class path (neither a stock algorithm nor an installed plugin)"""
    return name not in STOCK_ALGOS and name not in entry_points() and ("." in name or ":" in name)


def zoo_name(name: str) -> str:
    """
    :param name: an ``--algo`` name
    :return: its name in the zoo's tables and log folders: ``package.module.Class`` for an ad hoc
        ``package.module:Class``, the name itself otherwise (no import)
    """
    return name.replace(":", ".") if is_ad_hoc(name) else name


def source(entry_point: metadata.EntryPoint) -> str:
    """:return: ``"<distribution> <version>"`` of an entry point"""
    return distribution(entry_point).removeprefix("an ")


def clash(name: str) -> str | None:
    """:return: why the installed plugin ``name`` cannot be used as it clashes (None: it does not)"""
    declared = entry_points().get(name, [])
    if declared and name in STOCK_ALGOS:
        zoo = f"{ZOO_DISTRIBUTION} {_version(ZOO_DISTRIBUTION)}"
        return (
            f"plugin {name!r} ({describe(declared[0])}) has the name of a stock algorithm of {zoo}: "
            f"{distribution(declared[0])} must give it another name"
        )
    if len(declared) > 1:
        both = " and ".join(f"{distribution(point)} ({point.name} = {point.value})" for point in declared)
        return f"plugin {name!r} is declared by {len(declared)} distributions, {both}: uninstall one of them"
    return None


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "(not installed)"


@functools.cache
def algorithm(name: str) -> Algorithm | None:
    """
    The algorithm ``--algo name`` runs, its plugin imported now.

    :param name: a stock zoo name, an installed plugin's, or an ad hoc ``package.module:Class`` (or
        ``package.module.Class``) whose object is an algorithm class or an :class:`~sb3_course.AlgorithmPlugin`
    :return: the algorithm; None when the name is none of those (left to the zoo, which lists its choices)
    :raises PluginError: (a ``ValueError``: one line from the launcher) naming the plugin and its entry point, or
        both distributions of a clash, or the ad hoc path that does not import
    """
    why = clash(name)
    if why is not None:
        raise PluginError(why)
    declared = entry_points().get(name)
    if declared:
        plugin, algorithm_class = load_algorithm(declared[0])
        return Algorithm(name, source(declared[0]), plugin, algorithm_class)
    if name in STOCK_ALGOS:
        return Algorithm(name, "zoo")
    if not is_ad_hoc(name):
        return None
    try:
        plugin = as_plugin(resolve(name))
        algorithm_class = plugin.algorithm_class()
    except Exception as error:
        raise PluginError(
            f"--algo {name}: cannot import it ({type(error).__name__}: {' '.join(str(error).split())}): expected a stock "
            "algorithm, an installed plugin (`sb3-course algorithms` lists them) or package.module:Class importable here"
        ) from error
    return Algorithm(zoo_name(name), "ad hoc", plugin, algorithm_class)


def installed() -> Iterator[Algorithm]:
    """:return: the installed plugins that can be used, imported now (one that fails to import or clashes is left out)"""
    for name in entry_points():
        try:
            found = algorithm(name)
        except PluginError:
            continue
        if found is not None:
            yield found


def off_policy(name: str) -> bool:
    """:return: whether the launcher loads ``--algo name``'s models with ``buffer_size=1`` (see :class:`Algorithm`)"""
    found = algorithm(name)
    return found is not None and found.off_policy


def plugin_names() -> list[str]:
    """:return: the names of the installed plugins, ours included (metadata only: nothing imported)"""
    return list(entry_points())


def listing(name: str) -> dict[str, Any]:
    """
    What ``sb3-course algorithms`` says of the installed plugin ``name``, importing its entry point's module but not
    the class it names as a string (so listing ours imports no torch).

    :return: ``source``, ``plugin`` (None when broken) and ``error`` (None when it loads)
    """
    declared = entry_points()[name]
    why = clash(name)
    if why is not None:
        return {"source": ", ".join(source(entry_point) for entry_point in declared), "plugin": None, "error": why}
    from importlib.util import find_spec

    from sb3_course.common.plugin import load_plugin

    try:
        plugin = load_plugin(declared[0])
        if isinstance(plugin.algorithm, str):
            module = plugin.algorithm.partition(":")[0]
            if find_spec(module) is None:
                raise ModuleNotFoundError(f"No module named {module!r}")
    except PluginError as error:
        return {"source": source(declared[0]), "plugin": None, "error": str(error)}
    except (ImportError, ValueError) as error:
        message = f"plugin {name!r} ({describe(declared[0])}) failed to import: {type(error).__name__}: {error}"
        return {"source": source(declared[0]), "plugin": None, "error": message}
    return {"source": source(declared[0]), "plugin": plugin, "error": None}
