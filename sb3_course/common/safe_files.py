"""
The files the zoo writes beside a model, read without running what they hold (``sb3_course.safe_load`` reads the zip).

* ``config.yml`` / ``args.yml``: the zoo reads them with ``yaml.UnsafeLoader``, which builds any Python object a tag
  names (``!!python/object/apply:os.system [...]`` runs a command). :class:`ZooYamlLoader` builds what the zoo writes
  there (YAML's own types, ``OrderedDict``, tuples, torch / SB3 classes) and refuses any other tag, naming the file
  and the tag; :func:`saved_hyperparams` is the zoo's ``get_saved_hyperparams`` with it, and without ``eval()`` of a
  string ``normalize``.
* ``vecnormalize.pkl`` and ``replay_buffer.pkl``: pickles, rebuilt by :class:`RestrictedUnpickler`, whose
  ``find_class`` admits only what SB3's ``VecNormalize`` / replay buffers hold (their classes, numpy arrays, dtypes
  and random generators, gymnasium spaces, ``torch.device``); any other global is refused, naming the file.
"""

import ast
import importlib
import os
import pickle
import sys
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from contextlib import suppress
from importlib.metadata import packages_distributions
from pathlib import Path
from typing import IO, Any, NoReturn

import gymnasium as gym
import yaml
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

from sb3_course.common.safe_load import BUFFER_MODULES, UnsafeFileError, classes_in, is_code, named_class

PYTHON_TAG = "tag:yaml.org,2002:python/"
# what un-pickling a VecNormalize / a replay buffer calls: numpy's arrays, scalars, dtypes and random generators
# (``numpy.core`` is numpy 1's name of ``numpy._core``), gymnasium's spaces
NUMPY_GLOBALS = [
    *("numpy:dtype", "numpy:ndarray", "numpy._core.multiarray:_reconstruct", "numpy._core.multiarray:scalar"),
    *("numpy._core.numeric:_frombuffer", "numpy.random._pickle:__generator_ctor", "numpy.random._pickle:__randomstate_ctor"),
    *("numpy.random._pickle:__bit_generator_ctor", "numpy.random._pcg64:PCG64", "numpy.random._pcg64:PCG64DXSM"),
    *("numpy.random._mt19937:MT19937", "numpy.random._philox:Philox", "numpy.random._sfc64:SFC64"),
    *("numpy.random.bit_generator:SeedSequence", "numpy.random.bit_generator:__pyx_unpickle_SeedSequence"),
]
SPACE_GLOBALS = [
    f"gymnasium.spaces.{module}:{name}"
    for module, name in (
        ("box", "Box"),
        ("discrete", "Discrete"),
        ("multi_discrete", "MultiDiscrete"),
        ("multi_binary", "MultiBinary"),
        ("dict", "Dict"),
        ("tuple", "Tuple"),
    )
]
VEC_NORMALIZE_GLOBALS = [*NUMPY_GLOBALS, *SPACE_GLOBALS, "collections:OrderedDict"]
VEC_NORMALIZE_GLOBALS += ["stable_baselines3.common.vec_env.vec_normalize:VecNormalize"]
VEC_NORMALIZE_GLOBALS += ["stable_baselines3.common.running_mean_std:RunningMeanStd"]
BUFFER_GLOBALS = [*NUMPY_GLOBALS, *SPACE_GLOBALS, "collections:OrderedDict", "torch:device"]
BUFFER_GLOBALS += ["stable_baselines3.her.goal_selection_strategy:GoalSelectionStrategy"]  # HER's


# ---- config.yml / args.yml -------------------------------------------------------------------------------------------


def _tag_name(tag: str) -> str:
    return f"!!{tag.removeprefix('tag:yaml.org,2002:')}" if tag.startswith("tag:yaml.org,2002:") else tag


def _refuse_tag(loader: yaml.SafeLoader, node: yaml.Node, why: str = "builds a Python object, running code") -> NoReturn:
    where = node.start_mark
    raise UnsafeFileError(
        f"Refusing {where.name!r}: its tag {_tag_name(node.tag)!r} (line {where.line + 1}) {why}; the "
        "zoo writes only YAML's types, OrderedDict, tuples and torch / SB3 classes there"
    )


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> OrderedDict:
    """``!!python/object/apply:collections.OrderedDict [[[key, value], ...]]``, as ``yaml.dump`` writes one."""
    if not isinstance(node, yaml.SequenceNode) or len(node.value) != 1 or not isinstance(node.value[0], yaml.SequenceNode):
        _refuse_tag(loader, node, "is not in the form yaml.dump writes (one list of [key, value] pairs)")
    pairs = loader.construct_sequence(node.value[0], deep=True)
    if not all(isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], (str, int, float, bool)) for pair in pairs):
        _refuse_tag(loader, node, "holds something else than [key, value] pairs of plain keys")
    return OrderedDict(pairs)


def _tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple:
    if not isinstance(node, yaml.SequenceNode):
        _refuse_tag(loader, node, "is not a list")
    return tuple(loader.construct_sequence(node, deep=True))


def _name(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> type:
    """``!!python/name:torch.nn.modules.activation.ReLU ''`` (a ``-params`` class): torch / SB3 classes only."""
    buffers = {f"{cls.__module__}.{cls.__qualname__}": cls for cls in classes_in(BUFFER_MODULES, ReplayBuffer)}
    if isinstance(node, yaml.ScalarNode) and not node.value and suffix in buffers:
        return buffers[suffix]
    try:
        if isinstance(node, yaml.ScalarNode) and not node.value:
            return named_class(Path(node.start_mark.name), "", f"<class '{suffix}'>")
    except UnsafeFileError:
        pass
    _refuse_tag(loader, node, "names something else than a torch layer or optimizer, a SB3 extractor or replay buffer")


class ZooYamlLoader(yaml.SafeLoader):
    """YAML's own types (as ``yaml.safe_load``) and what the zoo's dumps add: ``OrderedDict``, tuples, torch classes."""


ZooYamlLoader.add_constructor(f"{PYTHON_TAG}object/apply:collections.OrderedDict", _ordered_dict)
ZooYamlLoader.add_constructor(f"{PYTHON_TAG}tuple", _tuple)
ZooYamlLoader.add_multi_constructor(f"{PYTHON_TAG}name:", _name)
ZooYamlLoader.add_multi_constructor(PYTHON_TAG, lambda loader, suffix, node: _refuse_tag(loader, node))
ZooYamlLoader.add_constructor(None, _refuse_tag)  # any other tag (``!local``, an unknown ``tag:...``)


def read_zoo_yaml(path: str | Path) -> dict[str, Any]:
    """
    :param path: a zoo ``config.yml`` / ``args.yml`` (or any YAML file of a mapping)
    :return: its content as a dict (built by :class:`ZooYamlLoader`: nothing run)
    :raises UnsafeFileError: naming the file and a tag that would build another Python object
    :raises ValueError: naming the file, when it is not YAML or not a mapping
    """
    try:
        with open(path, "rb") as file:  # (bytes: yaml reads the encoding, and names the file in its marks)
            content = yaml.load(file, Loader=ZooYamlLoader)
    except UnsafeFileError:
        raise
    except (yaml.YAMLError, ValueError, TypeError, IndexError, KeyError, AttributeError, RecursionError) as error:
        # (PyYAML's ``!!int`` / ``!!bool`` / ``!!timestamp`` of a malformed scalar raise the built-in errors, without the file)
        raise ValueError(
            f"Invalid {str(path)!r}: not a YAML file the zoo wrote ({'; '.join(str(error).splitlines())})"
        ) from error
    if content is not None and not isinstance(content, dict):
        raise ValueError(f"Invalid {str(path)!r}: it holds a {type(content).__name__}, expected a mapping of keys to values")
    return dict(content or {})


def literal_kwargs(text: str, path: str | Path, key: str) -> dict[str, Any]:
    """
    :param text: the zoo's string of keyword arguments, ``"dict(norm_obs=True, gamma=0.99)"`` or ``"{'norm_obs': True}"``
    :return: those arguments, read as literals (``ast.literal_eval``), never evaluated
    :raises UnsafeFileError: for anything else, naming ``path`` and its entry ``key``
    """
    kwargs: Any = None
    with suppress(SyntaxError, ValueError, TypeError, MemoryError, RecursionError):
        tree = ast.parse(text, mode="eval").body
        if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
            kwargs = {keyword.arg: ast.literal_eval(keyword.value) for keyword in tree.keywords}
        else:
            kwargs = ast.literal_eval(tree)
    if isinstance(kwargs, dict) and all(isinstance(name, str) for name in kwargs):
        return kwargs
    raise UnsafeFileError(
        f"Refusing {str(path)!r}: its entry {key!r} is {text[:80]!r}, which the zoo would eval(); "
        "expected true, false or literal arguments: 'dict(norm_obs=True, norm_reward=False)'"
    )


def _wrapper_names(value: Any) -> Iterator[tuple[Any, Any]]:
    """The ``(name, kwargs)`` of an ``env_wrapper`` / ``vec_env_wrapper`` entry, as the zoo's ``get_wrapper_class`` does."""
    for item in value if isinstance(value, list) else [] if value is None else [value]:
        yield next(iter(item.items())) if isinstance(item, dict) and len(item) == 1 else (item, {})


def check_wrappers(path: str | Path, hyperparams: Mapping[str, Any]) -> None:
    """
    :raises UnsafeFileError: unless each ``env_wrapper`` / ``vec_env_wrapper`` of ``hyperparams`` names a gymnasium /
        SB3 ``VecEnv`` wrapper class of an installed package, with a mapping of arguments (the zoo imports the module
        named and calls what it finds with the env)
    """
    for key, base in (("env_wrapper", gym.Wrapper), ("vec_env_wrapper", VecEnvWrapper)):
        for name, kwargs in _wrapper_names(hyperparams.get(key)):
            module_name, _, class_name = str(name).rpartition(".")
            found = None
            # a package that is installed (or imported), not a module lying in the current folder
            top = module_name.partition(".")[0]
            if isinstance(name, str) and (top in sys.modules or top in packages_distributions()):
                with suppress(ImportError):
                    found = getattr(importlib.import_module(module_name), class_name, None)
            if not (isinstance(found, type) and issubclass(found, base) and isinstance(kwargs, dict)):
                raise UnsafeFileError(
                    f"Refusing {str(path)!r}: its entry {key!r} names {name!r} with {kwargs!r}; "
                    f"expected a {base.__module__}.{base.__qualname__} class of an installed package "
                    "and a mapping of its arguments"
                )


def saved_hyperparams(
    stats_path: str, norm_reward: bool = False, test_mode: bool = False
) -> tuple[dict[str, Any], str | None]:
    """
    The zoo's ``rl_zoo3.utils.get_saved_hyperparams`` (same arguments and result), its ``config.yml`` read with
    :func:`read_zoo_yaml`, a string ``normalize`` read as literals, and its wrappers checked (:func:`check_wrappers`).
    """
    if not os.path.isdir(stats_path):
        return {}, None
    config_file = os.path.join(stats_path, "config.yml")
    if os.path.isfile(config_file):
        hyperparams = read_zoo_yaml(config_file)
        hyperparams["normalize"] = hyperparams.get("normalize", False)
        check_wrappers(config_file, hyperparams)
    else:
        hyperparams = {"normalize": os.path.isfile(os.path.join(stats_path, "obs_rms.pkl"))}
    normalize = hyperparams["normalize"]
    if normalize:
        if isinstance(normalize, str):
            normalize_kwargs = literal_kwargs(normalize, config_file, "normalize")
            if test_mode:
                normalize_kwargs["norm_reward"] = norm_reward
        elif isinstance(normalize, dict):
            normalize_kwargs = normalize
        else:
            normalize_kwargs = {"norm_obs": normalize, "norm_reward": norm_reward}
        hyperparams["normalize_kwargs"] = normalize_kwargs
    return hyperparams, stats_path


# ---- vecnormalize.pkl / replay_buffer.pkl ----------------------------------------------------------------------------


def _resolve(spec: str) -> tuple[tuple[str, str], Any]:
    """:return: the ``(module, name)`` pickle names for ``"module:name"``, and the object it is"""
    module_name, name = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError:  # numpy 1 names numpy._core numpy.core
        module = importlib.import_module(module_name.replace("numpy._core", "numpy.core"))
    return (module_name, name), getattr(module, name)


def _pickle_names(specs: list[str], classes: list[type]) -> dict[tuple[str, str], Any]:
    """:return: the objects ``find_class`` may give, by their pickled ``(module, name)`` (numpy 1 and 2 spellings)"""
    names = dict(_resolve(spec) for spec in specs)
    names.update({(module.replace("numpy._core", "numpy.core"), name): found for (module, name), found in names.items()})
    names.update({(cls.__module__, cls.__qualname__): cls for cls in classes})
    return names


def _same_attributes(cls: type, saved: dict[str, Any]) -> bool:
    return vars(cls).keys() == saved.keys() and all(vars(cls)[name] is value for name, value in saved.items())


class RestrictedUnpickler(pickle.Unpickler):
    """
    ``pickle.Unpickler`` whose ``find_class`` gives only the objects of ``allowed`` and refuses any other, naming the
    file; what the pickle holds is rebuilt only from those (constructors of data: nothing else can be called).

    :param file: the open pickle
    :param path: its name, for the messages
    :param allowed: the objects it may name, by pickled ``(module, name)``
    :param what: what the file should hold, for the messages (``"a VecNormalize"``)
    :param fix: how to load it anyway, for the messages
    """

    def __init__(self, file: IO[bytes], path: str, allowed: dict[tuple[str, str], Any], what: str, fix: str):
        super().__init__(file)
        self.path, self.allowed, self.what, self.fix = path, allowed, what, fix

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in self.allowed:
            raise UnsafeFileError(
                f"Refusing {self.path!r}: it un-pickles {module}.{name}, which is not part of {self.what} "
                f"(its classes, numpy arrays, gymnasium spaces, plain types); {self.fix}"
            )
        return self.allowed[(module, name)]

    def load_checked(self, expected: tuple[type, ...]) -> Any:
        """:return: the object, one of the ``expected`` classes, with no attribute that hides a method of its class"""
        # a BUILD of a class itself would set its attributes: the classes are kept as they were
        classes = {found: dict(vars(found)) for found in self.allowed.values() if isinstance(found, type)}
        try:
            loaded = self.load()
        except UnsafeFileError:
            raise
        except Exception as error:  # a truncated or corrupt pickle
            raise ValueError(
                f"Invalid {self.path!r}: not a pickle of {self.what} ({type(error).__name__}: {error})"
            ) from error
        finally:
            changed = [cls for cls, saved in classes.items() if not _same_attributes(cls, saved)]
            for cls in changed:
                for name in set(vars(cls)) - set(classes[cls]):
                    delattr(cls, name)
                for name, value in classes[cls].items():
                    if vars(cls).get(name) is not value:
                        setattr(cls, name, value)
        shadowing = sorted(name for name in getattr(loaded, "__dict__", {}) if is_code(type(loaded), name))
        if changed or type(loaded) not in expected or shadowing:
            found = f"sets attributes of {changed[0].__name__}" if changed else f"holds a {type(loaded).__name__}"
            found = f"sets {', '.join(shadowing)}, methods of {type(loaded).__name__}" if shadowing and not changed else found
            raise UnsafeFileError(f"Refusing {self.path!r}: it {found}, expected {self.what}; {self.fix}")
        return loaded


def load_vec_normalize(load_path: str, venv: VecEnv) -> VecNormalize:
    """``VecNormalize.load(load_path, venv)`` with :class:`RestrictedUnpickler`: its statistics, nothing run."""
    allowed = _pickle_names(VEC_NORMALIZE_GLOBALS, [])
    with open(load_path, "rb") as file:
        fix = "load it with VecNormalize.load if you trust it"
        vec_normalize = RestrictedUnpickler(file, str(load_path), allowed, "a VecNormalize", fix).load_checked((VecNormalize,))
    obs_rms = vec_normalize.__dict__.get("obs_rms")
    statistics = [vec_normalize.__dict__.get("ret_rms"), *(obs_rms.values() if isinstance(obs_rms, dict) else [obs_rms])]
    if not all(isinstance(rms, RunningMeanStd) for rms in statistics):
        raise ValueError(f"Invalid {str(load_path)!r}: its obs_rms / ret_rms are not SB3 RunningMeanStd statistics")
    vec_normalize.set_venv(venv)
    return vec_normalize


def load_replay_buffer_pkl(path: str | Path, verbose: int = 0) -> ReplayBuffer:
    """SB3's ``load_from_pkl`` of a replay buffer with :class:`RestrictedUnpickler` (SB3's, HER's, sb3-contrib's)."""
    buffer_classes = classes_in(BUFFER_MODULES, ReplayBuffer)
    allowed = _pickle_names(BUFFER_GLOBALS, buffer_classes)
    file = open_path(path, "r", verbose=verbose, suffix="pkl")
    name = getattr(file, "name", str(path))
    fix = "load it with model.load_replay_buffer() if you trust it"
    try:
        return RestrictedUnpickler(file, str(name), allowed, "a SB3 replay buffer", fix).load_checked(tuple(buffer_classes))
    finally:
        if isinstance(path, (str, Path)):
            file.close()


def load_results_pickle(file: IO[bytes], path: str, fix: str) -> dict[str, Any]:
    """
    A pickle of plain results (the zoo's ``all_plots -o`` file: dicts, lists, strings, numpy arrays) with
    :class:`RestrictedUnpickler`: nothing but numpy's constructors of data can be called.

    :param file: the open pickle
    :param path: its name, for the messages
    :param fix: how to load it anyway, for the messages
    :return: the dict it holds
    """
    allowed = _pickle_names([*NUMPY_GLOBALS, "collections:OrderedDict"], [])
    return RestrictedUnpickler(file, path, allowed, "post-processed results", fix).load_checked((dict, OrderedDict))
