"""
Load a SB3-family model zip (Stable-Baselines3, sb3-contrib, ours) without un-pickling anything.

SB3's ``load`` un-cloudpickles every entry of the zip's ``data`` that JSON could not hold (the policy class, the
spaces, the schedules, ...): a zip from a stranger can run any code (SB3 #1852, #2281). Beside each pickle SB3
writes plain JSON fields (the class's module and methods, a space's bounds, a schedule's values); ``safe_load``
rebuilds the objects from those, the classes only from an allowlist of the installed SB3 / sb3-contrib / sb3-course
classes and those of the installed plugins (:mod:`sb3_course.common.plugin`: it grows with what the user installs,
never with what a zip says), reads the tensors with ``torch.load(..., weights_only=True)``, and refuses, naming the
key, a zip that needs an object it cannot rebuild. The pickles themselves are never decoded.
"""

import contextlib
import importlib
import inspect
import json
import re
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common import utils as sb3_utils
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file, recursive_getattr
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv

from sb3_course.common.models import ALGORITHM_PACKAGES, algorithm_classes
from sb3_course.common.plugin import installed_algorithm, installed_algorithms
from sb3_course.common.saved_fields import SERIALIZED, UnsafeFileError, is_pickle, plain_space, refuse, schedule

# run state that is reset before training anyway (``load(env=...)`` discards ``_last_obs`` too; SARSA's next actions
# go with it): not restored
RUN_STATE: tuple[str, ...] = ("_last_obs", "_last_episode_starts", "_last_original_obs", "_next_actions", "_next_states")
RUN_STATE += ("ep_info_buffer", "ep_success_buffer")
# recomputed by every ``_setup_model`` from plain fields (``learning_rate``, ``exploration_*``) when not rebuilt
RECOMPUTED = ("lr_schedule", "exploration_schedule")
# used only to train further and stored by SB3 without a plain copy: the algorithm's default unless given
TRAINING_ONLY = ("train_freq", "action_noise")
# a directory named inside the zip: a loaded model writes there only if the caller gives it again
FILE_FIELDS = ("tensorboard_log",)
SPACES = ("observation_space", "action_space")
BUFFER_MODULES = (
    "stable_baselines3.common.buffers",
    "stable_baselines3.her.her_replay_buffer",
    "sb3_contrib.common.recurrent.buffers",
    "sb3_contrib.common.maskable.buffers",
)
# where a class named in a zip may come from, by what it must be
CLASS_MODULES: dict[type, tuple[str, ...]] = {
    BaseFeaturesExtractor: ("stable_baselines3.common.torch_layers", "sb3_course.common.torch_layers"),
    th.nn.Module: ("torch.nn.modules.",),
    th.optim.Optimizer: ("torch.optim.",),
}
_FUNCTION = re.compile(r"<function ([\w.<>]+)\.\w+ at 0x[0-9a-f]+>")
_CLASS = re.compile(r"<class '([\w.]+)'>")


def read_data(path: str | Path) -> dict[str, Any]:
    """:return: the zip's ``data`` entry as JSON (the pickled entries stay base64 text, never decoded)"""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError) as error:
        raise ValueError(f"{str(path)!r} is not a SB3 model zip (no JSON 'data' entry): {error}") from error
    if not isinstance(data, dict):
        raise ValueError(f"{str(path)!r} is not a SB3 model zip: its 'data' entry is not a JSON object")
    return data


def _class_fingerprint(entry: dict[str, Any]) -> tuple[Any, set[str]]:
    """The module of a class and the classes that own the functions of its ``__dict__``, as SB3 writes them."""
    owners = {match.group(1) for value in entry.values() for match in _FUNCTION.finditer(str(value))}
    return entry.get("__module__"), owners


def saved_class(path: Path, key: str, entry: Any, allowed: Iterable[type]) -> type:
    """
    :param entry: the ``data`` entry of a pickled class: its plain fields name its module and its own methods
    :param allowed: the classes it may be
    :return: the one of ``allowed`` with the same module and methods
    """
    if not is_pickle(entry):
        raise refuse(path, key, "is not a class SB3 saved")
    fingerprint = _class_fingerprint(entry)
    found = {cls for cls in allowed if _class_fingerprint({"__module__": cls.__module__, **vars(cls)}) == fingerprint}
    if len(found) > 1:
        keys = set(entry) - {":type:", SERIALIZED}
        found = {cls for cls in found if set(vars(cls)) == keys}
    if len(found) != 1:
        module, owners = fingerprint
        raise refuse(path, key, f"names a class ({module}: {', '.join(sorted(owners)) or '?'}) that is not an allowed one")
    return found.pop()


def named_class(path: Path, key: str, text: str) -> type:
    """A class written as ``"<class 'module.Name'>"``, imported only from the modules of ``CLASS_MODULES``."""
    match, cls = _CLASS.fullmatch(text), None
    module_name, _, name = match.group(1).rpartition(".") if match else ("", "", "")
    for base, prefixes in CLASS_MODULES.items():
        if module_name and any(module_name == prefix or module_name.startswith(prefix) for prefix in prefixes):
            with contextlib.suppress(ImportError):
                cls = getattr(importlib.import_module(module_name), name, None)
            if isinstance(cls, type) and issubclass(cls, base) and (cls.__module__, cls.__qualname__) == (module_name, name):
                return cls
    # the layers an installed plugin names (its zoo_names), already imported by it: the zip's text only picks one
    if match and module_name:
        for cls in plugin_layers():
            if (cls.__module__, cls.__qualname__) == (module_name, name):
                return cls
    raise refuse(
        path,
        key,
        f"names {text[:80]!r}, not an allowed class (torch layers and optimizers, SB3 extractors, "
        "the layers of the installed plugins)",
    )


def plugin_layers() -> list[type]:
    """:return: the classes of the installed plugins' ``zoo_names`` that are layers (of ``CLASS_MODULES``' kinds)"""
    layers = []
    for plugin, _ in installed_algorithms():
        with contextlib.suppress(Exception):  # a name that does not import: that plugin's problem, when it is used
            objects = plugin.zoo_objects()
            layers += [obj for obj in objects.values() if isinstance(obj, type) and issubclass(obj, tuple(CLASS_MODULES))]
    return layers


def _policy_kwargs(path: Path, entry: Any) -> dict[str, Any]:
    """``policy_kwargs``: plain JSON, or the plain fields of a pickled dict whose classes are allowed ones."""
    if not isinstance(entry, dict):
        raise refuse(path, "policy_kwargs", f"is {str(entry)[:40]!r}, not a mapping")
    if not is_pickle(entry):
        kwargs = dict(entry)
    else:
        kwargs = {}
        for name, value in entry.items():
            if name in (":type:", SERIALIZED):
                continue
            if isinstance(value, str) and value[:1] in "<{[(":
                value = named_class(path, f"policy_kwargs.{name}", value)
            kwargs[name] = value
    kwargs.pop("device", None)
    net_arch = kwargs.get("net_arch")
    if net_arch and isinstance(net_arch, list) and isinstance(net_arch[0], dict):
        kwargs["net_arch"] = net_arch[0]  # SB3 < 1.8 format, as BaseAlgorithm.load converts it
    return kwargs


def classes_in(module_names: Sequence[str], base: type) -> list[type]:
    """:return: the subclasses of ``base`` defined in those of the modules that are installed"""
    found = []
    for name in module_names:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        found += [cls for cls in vars(module).values() if isinstance(cls, type) and issubclass(cls, base)]
    return [cls for cls in found if cls.__module__ in module_names]


def policy_classes(algo_class: type[BaseAlgorithm]) -> list[type]:
    """:return: the policies of ``algo_class``: its aliases and the policies defined in its ``policies`` module"""
    package = algo_class.__module__.rpartition(".")[0]
    # (a class of a top-level module, e.g. a user's own file named with --algo module:Class, has no package)
    return [*algo_class.policy_aliases.values(), *classes_in([f"{package}.policies"] if package else [], BasePolicy)]


def _stores_all_parameters(algo_class: type[BaseAlgorithm], data: dict[str, Any]) -> bool:
    """Whether every hyperparameter of ``algo_class`` is a key of ``data`` (SB3 saves them as attributes)."""
    parameters = set(inspect.signature(algo_class.__init__).parameters) - {"self", "policy", "env", "device"}
    return all(name in data or f"_{name}" in data for name in parameters if not name.startswith("_"))


def _classes(
    path: Path, data: dict[str, Any], algo: str | type[BaseAlgorithm] | None, given: dict[str, Any]
) -> tuple[type[BaseAlgorithm], Any]:
    """The algorithm class (``algo``, or found from the saved policy) and the policy class of the zip."""
    known = {name: cls for package in ALGORITHM_PACKAGES for name, cls in algorithm_classes(package).items()}
    if isinstance(algo, str):
        by_name = {name.replace("_", ""): cls for name, cls in known.items()}
        # else an installed plugin's --algo name
        found_class = by_name.get(algo.lower().replace("_", "")) or installed_algorithm(algo)
        if found_class is None:
            raise ValueError(
                f"Unknown algorithm {algo!r}: expected one of {', '.join(sorted(known))}, an installed "
                "plugin's name or a class"
            )
        algo = found_class
    candidates = [algo] if algo is not None else list(known.values())
    entry = given.get("policy_class", data.get("policy_class"))
    if "policy_class" in given or isinstance(entry, str):
        # a class given by the caller, or a policy alias ("MlpPolicy")
        found = {cls: entry for cls in candidates if "policy_class" in given or entry in cls.policy_aliases}
    else:
        found = {}
        # the installed plugins' algorithms only when no stock one saved it (a plugin subclassing PPO saves as PPO does)
        plugins = [] if algo is not None else [cls for _, cls in installed_algorithms() if cls not in candidates]
        for classes in (candidates, plugins):
            for cls in classes:
                with contextlib.suppress(UnsafeFileError):
                    found[cls] = saved_class(path, "policy_class", entry, policy_classes(cls))
            if found:
                break
        if not found:
            saved_class(path, "policy_class", entry, [])  # refuses, naming the class
    if len(found) > 1:
        found = {cls: policy for cls, policy in found.items() if _stores_all_parameters(cls, data)} or found
    if len(found) != 1:
        names = ", ".join(sorted(cls.__name__ for cls in found)) or "none"
        raise ValueError(f"Cannot tell which algorithm saved {str(path)!r} (could be: {names}): pass algo=")
    return next(iter(found.items()))


def _rebuild(path: Path, key: str, entry: Any, data: dict[str, Any]) -> Any:
    """The value of one ``data`` entry, rebuilt from plain JSON; ``KeyError`` when it is to be left to the default."""
    if not is_pickle(entry) and key != "policy_kwargs":
        return entry
    if key in RUN_STATE:
        return None
    if key == "policy_kwargs":
        return _policy_kwargs(path, entry)
    if key in ("replay_buffer_class", "rollout_buffer_class"):
        return saved_class(path, key, entry, classes_in(BUFFER_MODULES, BaseBuffer))
    if "Schedule'>" in str(entry.get(":type:", "")) or key in RECOMPUTED:
        try:
            return schedule(path, key, entry)
        except UnsafeFileError:
            if key in RECOMPUTED:
                raise KeyError(key) from None
            raise
    if key == "target_entropy" and str(entry.get(":type:", "")).startswith("<class 'numpy.float"):
        # TQC's "auto" (a float given by the user is stored plain)
        return np.float32(-np.prod(data["action_space"].shape))
    if key in TRAINING_ONLY or key == "weights":  # ARS's weights: rebuilt from the policy's parameters after loading
        raise KeyError(key)
    raise refuse(path, key, f"exists only as a pickle ({entry.get(':type:', '?')})")


def _kind(value: Any) -> str:
    """:return: what a plain value is (``"a number"``, ``"True or False"``, ``"text"``), else the name of its type"""
    if isinstance(value, bool):
        return "True or False"
    return "a number" if isinstance(value, (int, float)) else "text" if isinstance(value, str) else type(value).__name__


def _check_kinds(path: Path, data: dict[str, Any], constructed: dict[str, Any], algo_class: type) -> None:
    """Refuse a plain entry of another kind than the default the constructor set (None passes; numbers for text)."""
    for key, value in data.items():
        expected = _kind(constructed.get(key))
        accepted = {expected, "NoneType", *(["a number"] if expected == "text" else [])}  # SB3's "auto" or a number
        if key in constructed and expected in ("a number", "True or False", "text") and _kind(value) not in accepted:
            raise refuse(path, key, f"is {str(value)[:40]!r}, where {algo_class.__name__} takes {expected}")


def is_code(algo_class: type, key: str) -> bool:
    """Whether ``key`` names a method, property or dunder of ``algo_class``: a zip's data must not shadow it."""
    attribute = inspect.getattr_static(algo_class, key, None)
    return key.startswith("__") or callable(attribute) or isinstance(attribute, (property, classmethod, staticmethod))


def _rebuild_all(path: Path, data: dict[str, Any], given: dict[str, Any], env: Any) -> tuple[dict[str, Any], list[str]]:
    """:return: the entries of ``data`` rebuilt (the spaces first), and those left to the algorithm's defaults"""
    rebuilt = {}
    for key in SPACES:
        try:
            rebuilt[key] = given[key] if key in given else plain_space(path, key, data.get(key) or {})
        except UnsafeFileError:
            if env is None:
                raise
            rebuilt[key] = getattr(env, key)  # when the zip's plain fields do not tell
    defaulted = []
    for key, entry in data.items():
        if key in given or key in SPACES or key == "policy_class":
            continue
        try:
            rebuilt[key] = _rebuild(path, key, entry, rebuilt)
        except KeyError:
            defaulted.append(key)
    return rebuilt, defaulted


def _load_tensors(path: Path, model: BaseAlgorithm, device: th.device) -> None:
    """The state dicts and torch variables of the zip, read with ``torch.load(..., weights_only=True)``."""
    _, params, pytorch_variables = load_from_zip_file(path, load_data=False, device=device)
    model.set_parameters(params, exact_match=True, device=device)
    for name, tensor in (pytorch_variables or {}).items():
        if tensor is None:
            continue  # SAC's log_ent_coef when ent_coef is fixed
        if not isinstance(recursive_getattr(model, name, None), th.Tensor):
            raise refuse(path, f"pytorch_variables.pth:{name}", "is not a tensor of this model", "remove it")
        recursive_getattr(model, name).data = tensor.data


def safe_load(
    path: str | Path,
    env: GymEnv | str | None = None,
    device: th.device | str = "auto",
    algo: str | type[BaseAlgorithm] | None = None,
    custom_objects: dict[str, Any] | None = None,
    **kwargs: Any,
) -> BaseAlgorithm:
    """
    ``ALGO.load(path)`` without un-pickling anything (see the module docstring). Run state (``_last_obs``, episode
    buffers) is not restored; ``train_freq`` and ``action_noise``, stored only as pickles, take the algorithm's
    defaults unless given (a warning says so); ``tensorboard_log`` and the files an FQI zip names are used only if
    given again.

    :param path: the model zip (``.zip`` may be left out, as with ``load``)
    :param env: the env to run it on (needed when the zip's spaces cannot be rebuilt, e.g. bounds numpy summarised)
    :param device: device to load it on
    :param algo: the algorithm (a name of sb3-course, SB3 or sb3-contrib, any case, e.g. ``"ppo"``, an installed
        plugin's ``--algo`` name, or a class); by default found from the saved policy class (among the installed
        plugins' algorithms when no stock one saved it)
    :param custom_objects: objects that replace the zip's entries of the same name, as for ``load``
    :param kwargs: attributes to change on the loaded model, as for ``load`` (e.g. ``buffer_size=1``)
    :return: the model
    :raises UnsafeFileError: (a ``ValueError``) naming the entry that only un-pickling could rebuild
    """
    path = Path(path)
    if not path.is_file() and Path(f"{path}.zip").is_file():
        path = Path(f"{path}.zip")
    if not path.is_file():
        raise ValueError(f"No saved model {str(path)!r}")
    data = read_data(path)
    given = {**(custom_objects or {}), **kwargs}
    algo_class, policy_class = _classes(path, data, algo, given)
    verbose = int(data.get("verbose", 0)) if isinstance(data.get("verbose", 0), int) else 0
    if env is not None:
        env = algo_class._wrap_env(maybe_make_env(env, verbose), verbose)
    rebuilt, defaulted = _rebuild_all(path, data, given, env)
    rebuilt.update(custom_objects or {})
    rebuilt.update({name: None for name in FILE_FIELDS if name not in given})
    if env is not None:
        sb3_utils.check_for_correct_spaces(env, rebuilt["observation_space"], rebuilt["action_space"])
        rebuilt["n_envs"] = env.num_envs
    device = sb3_utils.get_device(device)
    model = algo_class(policy=policy_class, env=env, device=device, _init_setup_model=False)  # type: ignore[call-arg]
    constructed = dict(model.__dict__)
    model.__dict__.update({key: value for key, value in rebuilt.items() if not is_code(algo_class, key)})
    # what SB3 never saves stays as the constructor set it (a crafted zip may hold it all the same)
    for key in set(model._excluded_save_params()) & set(rebuilt):
        del model.__dict__[key]
        model.__dict__.update({key: constructed[key]} if key in constructed else {})
    model.__dict__.update(kwargs)
    _check_kinds(
        path, {key: entry for key, entry in data.items() if key not in given and not is_pickle(entry)}, constructed, algo_class
    )
    try:
        model._setup_model()
        _load_tensors(path, model, device)
        if "weights" in defaulted and hasattr(model, "weights"):
            # ARS: the flat vector of its policy's parameters
            model.weights = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()
        if model.use_sde:
            model.policy.reset_noise()  # type: ignore[operator]
    except UnsafeFileError:
        raise
    except Exception as error:  # a plain value the algorithm cannot be built from (an edited or corrupt zip)
        raise ValueError(
            f"Cannot rebuild a {algo_class.__name__} from {str(path)!r}: {type(error).__name__}: {error}"
        ) from error
    left = sorted(set(defaulted) & set(TRAINING_ONLY))
    if left:
        warnings.warn(
            f"{str(path)!r} stores {', '.join(left)} only as a pickle: {algo_class.__name__}'s default is used "
            "(it matters only to train further: pass it to safe_load to set it)",
            stacklevel=2,
        )
    after_load = getattr(model, "_after_load", None)
    if callable(after_load):
        after_load(given)  # FQI: the files its zip names are opened only if given again
    return model
