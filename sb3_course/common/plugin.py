"""
The interface of an algorithm plugin: what a package declares in the entry-point group ``sb3_course.algorithms`` so
that ``sb3-course`` trains, tunes, runs and compares its algorithm as it does ours (docs/plugins.md).

An entry point ``name = package.module:obj`` of the group gives the ``--algo`` name; ``obj`` is an SB3
``BaseAlgorithm`` subclass, or an :class:`AlgorithmPlugin` describing one. The installed plugins are read from the
distributions' metadata (:func:`algorithm_entry_points`): nothing is imported until a plugin is loaded, and this
module imports nothing heavier than ``importlib.metadata``, so that the launcher's ``--help`` stays instant.

:func:`~sb3_course.common.safe_load.safe_load` accepts the classes of the installed plugins (their algorithms, and
the layers of their ``zoo_names``) and no other: what may be rebuilt from a zip grows with what the user installed,
never with what the zip says.
"""

import importlib.resources
import keyword
import os
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import stable_baselines3.common.base_class

ENTRY_POINT_GROUP = "sb3_course.algorithms"


class PluginError(ValueError):
    """A plugin that cannot be used: it fails to import, is not an algorithm, or its name clashes with another's."""


def resolve(path: str) -> Any:
    """:return: the object of ``"package.module:name"`` (or ``"package.module.name"``), imported now"""
    return pkgutil.resolve_name(path)


def _is_object_path(text: str) -> bool:
    """:return: whether ``text`` reads as ``"package.module:name"``"""
    module, colon, name = text.partition(":")
    return bool(colon) and all(part.isidentifier() for part in [*module.split("."), *name.split(".")])


@dataclass(frozen=True)
class AlgorithmPlugin:
    """
    What a package gives ``sb3-course`` for one algorithm: the value of an entry point of the group
    ``sb3_course.algorithms`` (or of ``--algo package.module:NAME``). Only ``algorithm`` is required; each string is
    imported when the algorithm is used, not when the plugins are listed.

    :param algorithm: the algorithm, a subclass of SB3's ``BaseAlgorithm``, or ``"package.module:Class"``
    :param hyperparams: its hyperparameter file, in the zoo's format (one entry per env id, or ``default``):
        ``"package:relative/path.yml"``, package data found with ``importlib.resources``, or a path. None: the
        algorithm has no shipped hyperparameters, ``sb3-course train`` then needs ``--conf-file``
    :param sampler: the Optuna search space of ``sb3-course train -optimize``, the zoo's signature
        ``sampler(trial, n_actions, n_envs, additional_args) -> dict`` of constructor kwargs, or
        ``"package.module:function"``. None: no ``-optimize``
    :param converter: turns a stored trial's ``trial.params`` back into constructor kwargs (``--trial-id``), or
        ``"package.module:function"``. None: no ``--trial-id``
    :param off_policy: whether the algorithm keeps a replay buffer (loaded with ``buffer_size=1`` where a model only
        acts: ``enjoy``, ``record-video``, ``collect``). None: whether it is an SB3 ``OffPolicyAlgorithm``
    :param zoo_names: names usable in the strings the zoo evaluates (a yml's ``policy_kwargs``, ``-params``), each
        ``"package.module:name"`` or the object, e.g. ``{"MyExtractor": "my_package.layers:MyExtractor"}``; the
        layers among them (features extractors, torch modules, optimizers) are also ones a saved zip may name
    """

    algorithm: type | str
    hyperparams: str | os.PathLike[str] | None = None
    sampler: Callable[..., dict[str, Any]] | str | None = None
    converter: Callable[[dict[str, Any]], dict[str, Any]] | str | None = None
    off_policy: bool | None = None
    zoo_names: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.algorithm, type) and not (isinstance(self.algorithm, str) and _is_object_path(self.algorithm)):
            raise TypeError(f"AlgorithmPlugin(algorithm={self.algorithm!r}): expected a class or 'package.module:Class'")
        package, colon, relative = str(self.hyperparams).partition(":")
        package_data = colon and relative and all(part.isidentifier() for part in package.split("."))
        if isinstance(self.hyperparams, str) and not package_data:
            raise TypeError(
                f"AlgorithmPlugin(hyperparams={self.hyperparams!r}): expected 'package:relative/path.yml' "
                "(package data) or a pathlib.Path"
            )
        for name in ("sampler", "converter"):
            value = getattr(self, name)
            if not (value is None or callable(value) or (isinstance(value, str) and _is_object_path(value))):
                raise TypeError(f"AlgorithmPlugin({name}={value!r}): expected a function or 'package.module:function'")
        if self.off_policy not in (None, True, False):
            raise TypeError(f"AlgorithmPlugin(off_policy={self.off_policy!r}): expected None, True or False")
        bad = [name for name in self.zoo_names if not (isinstance(name, str) and name.isidentifier())]
        bad += [name for name in self.zoo_names if keyword.iskeyword(str(name))]
        if bad:
            raise TypeError(f"AlgorithmPlugin(zoo_names=...): {', '.join(map(repr, bad))} are not Python names")
        object.__setattr__(self, "zoo_names", MappingProxyType(dict(self.zoo_names)))

    def algorithm_class(self) -> type["stable_baselines3.common.base_class.BaseAlgorithm"]:
        """
        :return: the algorithm class, imported now
        :raises TypeError: when it is not a ``BaseAlgorithm`` subclass
        """
        from stable_baselines3.common.base_class import BaseAlgorithm

        cls = resolve(self.algorithm) if isinstance(self.algorithm, str) else self.algorithm
        if not (isinstance(cls, type) and issubclass(cls, BaseAlgorithm)):
            raise TypeError(f"{self.algorithm!r} is {cls!r}, not a subclass of stable_baselines3's BaseAlgorithm")
        return cls

    def sampler_function(self) -> Callable[..., dict[str, Any]] | None:
        """:return: the Optuna sampler, imported now (None: none)"""
        return resolve(self.sampler) if isinstance(self.sampler, str) else self.sampler

    def converter_function(self) -> Callable[[dict[str, Any]], dict[str, Any]] | None:
        """:return: the converter of a trial's parameters, imported now (None: none)"""
        return resolve(self.converter) if isinstance(self.converter, str) else self.converter

    def conf_file(self) -> Path | None:
        """
        :return: the path of the hyperparameter file on disk (the zoo opens a path; a link of a source checkout is
            resolved), None when the plugin ships none
        """
        if self.hyperparams is None:
            return None
        if not isinstance(self.hyperparams, str):
            return Path(self.hyperparams)
        package, _, relative = self.hyperparams.partition(":")
        return Path(str(importlib.resources.files(package).joinpath(relative))).resolve()

    def is_off_policy(self, algorithm_class: type) -> bool:
        """
        :param algorithm_class: the class of ``algorithm``
        :return: whether it keeps a replay buffer
        """
        if self.off_policy is not None:
            return self.off_policy
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        return issubclass(algorithm_class, OffPolicyAlgorithm)

    def zoo_objects(self) -> dict[str, Any]:
        """:return: the objects of ``zoo_names``, imported now"""
        return {name: resolve(value) if isinstance(value, str) else value for name, value in self.zoo_names.items()}


def as_plugin(obj: Any) -> AlgorithmPlugin:
    """
    :param obj: what an entry point (or ``--algo package.module:NAME``) names: a plugin, or an algorithm class
    :return: the plugin
    :raises TypeError: for anything else
    """
    if isinstance(obj, AlgorithmPlugin):
        return obj
    if isinstance(obj, type):
        return AlgorithmPlugin(obj)
    raise TypeError(f"it is {obj!r}, neither a BaseAlgorithm subclass nor an sb3_course.AlgorithmPlugin")


def algorithm_entry_points() -> dict[str, list[metadata.EntryPoint]]:
    """
    :return: the entry points of the group ``sb3_course.algorithms`` of the installed distributions, by name (two
        or more under one name: a clash), read from their metadata only
    """
    found: dict[str, list[metadata.EntryPoint]] = {}
    for entry_point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(entry_point.name, []).append(entry_point)
    return found


def distribution(entry_point: metadata.EntryPoint) -> str:
    """:return: ``"name version"`` of the distribution that declares ``entry_point``"""
    dist = getattr(entry_point, "dist", None)
    return "an unknown distribution" if dist is None else f"{dist.metadata['Name']} {dist.version}"


def describe(entry_point: metadata.EntryPoint) -> str:
    """:return: ``"entry point NAME = VALUE, from distribution DIST VERSION"``, to name a plugin in a message"""
    return f"entry point {entry_point.name} = {entry_point.value}, from distribution {distribution(entry_point)}"


def load_plugin(entry_point: metadata.EntryPoint) -> AlgorithmPlugin:
    """
    Import the object of an entry point (not the algorithm class an :class:`AlgorithmPlugin` names as a string).

    :raises PluginError: naming the plugin, its entry point and the error, when it fails to import or is not a plugin
    """
    try:
        return as_plugin(entry_point.load())
    except Exception as error:
        raise PluginError(_failed(entry_point, error)) from error


def load_algorithm(
    entry_point: metadata.EntryPoint,
) -> tuple[AlgorithmPlugin, type["stable_baselines3.common.base_class.BaseAlgorithm"]]:
    """
    :return: the plugin of an entry point and its algorithm class, imported now
    :raises PluginError: naming the plugin, its entry point and the error
    """
    plugin = load_plugin(entry_point)
    try:
        return plugin, plugin.algorithm_class()
    except Exception as error:
        raise PluginError(_failed(entry_point, error)) from error


def _failed(entry_point: metadata.EntryPoint, error: Exception) -> str:
    message = " ".join(str(error).split())
    what = "failed to import" if isinstance(error, ImportError | AttributeError) else "is not usable"
    return f"plugin {entry_point.name!r} ({describe(entry_point)}) {what}: {type(error).__name__}: {message}"


def installed_algorithm(name: str) -> type["stable_baselines3.common.base_class.BaseAlgorithm"] | None:
    """
    :param name: an ``--algo`` name
    :return: the algorithm class of the installed plugin of that name (None: none, or two that clash)
    :raises PluginError: when that plugin fails to import
    """
    entry_points = algorithm_entry_points().get(name, [])
    return load_algorithm(entry_points[0])[1] if len(entry_points) == 1 else None


def installed_algorithms() -> list[tuple[AlgorithmPlugin, type["stable_baselines3.common.base_class.BaseAlgorithm"]]]:
    """:return: the installed plugins that load, with their algorithm classes (one failing to import is left out)"""
    loaded = []
    for entry_points in algorithm_entry_points().values():
        if len(entry_points) == 1:
            try:
                loaded.append(load_algorithm(entry_points[0]))
            except PluginError:
                continue
    return loaded
