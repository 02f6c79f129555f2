"""
Glue between sb3-course and rl-zoo3: register the algorithms of the installed plugins (ours among them), their optuna
samplers and converters in the zoo's own tables, so that the zoo's ``train``/``enjoy``/``record_video`` run them
unchanged. Which algorithms there are is :mod:`sb3_course.launcher.registry`'s business (the entry points
``sb3_course.algorithms``); nothing here imports torch or the zoo until ``register_with_zoo()``.
"""

import importlib
import importlib.resources
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_course.common.plugin import PluginError
from sb3_course.launcher import registry

if TYPE_CHECKING:
    from optuna.trial import BaseTrial

# Signatures of the zoo's optuna sampler and converter tables (rl_zoo3.hyperparams_opt)
Sampler = Callable[["BaseTrial", int, int, dict], dict[str, Any]]
Converter = Callable[[dict[str, Any]], dict[str, Any]]

_MISSING = object()


@contextmanager
def patched(owner: Any, name: str, value: Any) -> Iterator[None]:
    """
    Set the attribute ``name`` of ``owner`` (a class or a module of the zoo, SB3, argparse...) for the block, then
    restore it, or remove it where ``owner`` only inherited it: how the launcher changes the zoo without forking it.
    """
    saved = vars(owner).get(name, _MISSING)
    setattr(owner, name, value)
    try:
        yield
    finally:
        if saved is _MISSING:
            delattr(owner, name)
        else:
            setattr(owner, name, saved)


# The zoo modules whose globals the plugins' zoo_names go into, where the zoo eval()s its strings: exp_manager for the
# yml's policy_kwargs / replay_buffer_kwargs (ExperimentManager._preprocess_hyperparams), utils for ``-params`` (StoreDict)
_ZOO_EVAL_MODULES = ("rl_zoo3.exp_manager", "rl_zoo3.utils")
# the names register_with_zoo() put there (it may put them again; the zoo's own it never replaces)
_SET_NAMES: set[str] = set()


def register_with_zoo(*algos: str) -> None:
    """
    Put the algorithms of the installed plugins (ours among them) into ``rl_zoo3.utils.ALGOS`` and their
    samplers/converters into ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``, with the
    ``algos`` named by a command (an ad hoc ``package.module:Class`` too, under :func:`registry.zoo_name`). The zoo's
    dicts are mutated in place (train/enjoy/record_video imported them by reference). Idempotent.

    Also puts each plugin's ``zoo_names`` (ours: ``DQN2013CNN``) into the globals of ``rl_zoo3.exp_manager`` and
    ``rl_zoo3.utils``, where the zoo evaluates the yml's ``policy_kwargs`` strings and the ``-params`` values, so
    that ``policy_kwargs: "dict(features_extractor_class=DQN2013CNN, net_arch=[])"`` works in a hyperparameter file
    and on the command line, as the zoo's own names (``nn``, ``th``) do; those of the ``algos`` named come last.

    :param algos: the ``--algo`` names a command uses
    :raises PluginError: (a ``ValueError``) for a named algorithm whose plugin fails to import or clashes; a plugin
        not named that fails is left out
    """
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    named = [found for found in map(registry.algorithm, algos) if found is not None]
    used = [*registry.installed(), *named]
    for algorithm in used:
        if algorithm.plugin is None or algorithm.algorithm_class is None:
            continue  # a stock zoo algorithm
        ALGOS[algorithm.key] = algorithm.algorithm_class
        sampler, converter = algorithm.plugin.sampler_function(), algorithm.plugin.converter_function()
        # (the zoo's dicts are typed by their first values, hence the ignores)
        if sampler is not None:
            HYPERPARAMS_SAMPLER[algorithm.key] = sampler  # type: ignore[assignment]
        if converter is not None:
            HYPERPARAMS_CONVERTER[algorithm.key] = converter  # type: ignore[assignment]
    for module_name in _ZOO_EVAL_MODULES:
        module = importlib.import_module(module_name)
        for algorithm in used:
            for name, value in (algorithm.plugin.zoo_objects() if algorithm.plugin is not None else {}).items():
                if name in vars(module) and name not in _SET_NAMES:
                    if algorithm in named:
                        raise PluginError(
                            f"--algo {algorithm.key}: its plugin's zoo name {name!r} is one of {module_name}'s own"
                        )
                    continue
                setattr(module, name, value)
                _SET_NAMES.add(name)


def default_conf_file(algo: str) -> Path:
    """
    Path of our default hyperparameter file for ``algo``: the package data ``sb3_course/hyperparams/<algo>.yml``
    (in a source checkout a link to the repository's ``hyperparams/``).

    :param algo: the zoo name of the algorithm (e.g. ``"reinforce"``)
    :return: the path of the file (which may not exist, for an algorithm without one)
    """
    # the zoo opens a path on disk, not a resource inside a zip; resolved through the link of a source checkout
    return Path(str(importlib.resources.files("sb3_course.hyperparams") / f"{algo}.yml")).resolve()


def shipped_conf_file(algo: str) -> Path:
    """
    The hyperparameter file ``sb3-course train`` uses by default for ``algo``: its plugin's (ours:
    :func:`default_conf_file`), the zoo's own ``rl_zoo3/hyperparams/<algo>.yml`` for the stock ones.

    :param algo: the ``--algo`` name (e.g. ``"fqi"``, ``"dqn"``)
    :return: the path of the file
    :raises ValueError: for a plugin that ships none
    """
    found = registry.algorithm(algo)
    if found is not None and found.plugin is not None:
        conf = found.plugin.conf_file()
        if conf is None:
            raise ValueError(f"--algo {algo} ships no hyperparameters: give --conf-file FILE.yml")
        return conf
    import rl_zoo3

    return Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
