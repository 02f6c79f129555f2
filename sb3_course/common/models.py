"""
Saved models of any SB3-family algorithm (Stable-Baselines3, sb3-contrib, ours), loaded from their zip to act with:
the collection policy of FQI, given as ``"ALGO:PATH"`` or ``"PATH"``.
"""

import importlib
import inspect
import warnings
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

# where the ``ALGO`` of ``"ALGO:PATH"`` is looked up, imported by name when needed (common/ imports no algorithm folder)
ALGORITHM_PACKAGES = ("stable_baselines3", "sb3_contrib", "sb3_course.reinforce", "sb3_course.fqi", "sb3_course.tabular")


def algorithm_classes(package_name: str) -> dict[str, type[BaseAlgorithm]]:
    """
    :param package_name: a package that exports algorithms (``stable_baselines3``, ``sb3_course.fqi``, ...)
    :return: its concrete ``BaseAlgorithm`` classes (in ``__all__`` if it has one), by lower-case name
    """
    package = importlib.import_module(package_name)
    names = getattr(package, "__all__", dir(package))
    classes = {name: getattr(package, name) for name in names}
    return {
        name.lower(): cls
        for name, cls in classes.items()
        if isinstance(cls, type) and issubclass(cls, BaseAlgorithm) and not inspect.isabstract(cls)
    }


def split_model_spec(spec: str | Path) -> tuple[str, Path]:
    """:return: ``(ALGO, PATH)`` of ``"ALGO:PATH"``, or ``("", PATH)`` of a ``"PATH"`` alone"""
    algo_name, _, path_name = str(spec).rpartition(":") if ":" in str(spec) else ("", "", str(spec))
    return algo_name, Path(path_name)


def load_collection_model(spec: str | Path, device: th.device | str = "cpu", trust: bool = False) -> BaseAlgorithm:
    """
    Load a saved SB3-family model to collect data with.

    :param spec: ``"ALGO:PATH"`` (``ALGO`` a class name of stable_baselines3, sb3_contrib or sb3_course, any case,
        e.g. ``"ppo:logs/ppo.zip"``, or an installed plugin's ``--algo`` name), or a ``PATH`` alone, whose algorithm
        is then found from the saved policy class
    :param device: device to load it on
    :param trust: load it with ``ALGO.load``, which un-pickles the zip (runs what it holds: only a file you trust);
        by default with ``sb3_course.safe_load``, which un-pickles nothing (and refuses, naming the entry, a zip that
        only un-pickling could rebuild)
    :return: the model, loaded with a replay buffer of size 1 (it only acts)
    """
    from sb3_course.common.plugin import installed_algorithm
    from sb3_course.common.safe_load import UnsafeFileError, read_data, safe_load

    algo_name, path = split_model_spec(spec)
    if not path.is_file():
        raise ValueError(f"No saved model {str(path)!r}: expected the path of a saved model ('ALGO:PATH' or 'PATH')")
    candidates: dict[str, type[BaseAlgorithm]] = {}
    for package_name in ALGORITHM_PACKAGES:
        candidates.update(algorithm_classes(package_name))
    if algo_name:
        # a class name of the packages, else an installed plugin's --algo name
        found_class = candidates.get(algo_name.lower()) or installed_algorithm(algo_name)
        if found_class is None:
            raise ValueError(
                f"Unknown algorithm {algo_name!r} in collection_policy; known: {', '.join(sorted(candidates))} "
                "and the installed plugins' names"
            )
        algo_class = found_class
    else:
        entry = read_data(path).get("policy_class")
        module_name = str(entry.get("__module__", "?")) if isinstance(entry, dict) else "?"
        # the algorithm of the policy's package (stable_baselines3.dqn.policies -> DQN), among the known ones only
        found = {cls for cls in candidates.values() if cls.__module__.rpartition(".")[0] == module_name.rpartition(".")[0]}
        if len(found) != 1:
            raise ValueError(
                f"Cannot tell which algorithm saved {str(path)!r} (its policy comes from {module_name}): "
                f"use collection_policy='ALGO:{path}', e.g. 'ppo:{path}', or pass the loaded model"
            )
        algo_class = found.pop()
    kwargs: dict[str, Any] = {"buffer_size": 1} if issubclass(algo_class, OffPolicyAlgorithm) else {}
    if trust:
        return algo_class.load(path, device=device, **kwargs)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".* only as a pickle")  # train_freq...: it only acts
            return safe_load(path, device=device, algo=algo_class, **kwargs)
    except UnsafeFileError as error:
        raise UnsafeFileError(
            f"{error} (the collection_policy: allow_pickle=True loads it with {algo_class.__name__}.load, which un-pickles it)"
        ) from error
