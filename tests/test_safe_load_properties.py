"""
Hypothesis: what safe loading does with files nobody rehearsed. A saved zip whose ``data`` JSON is mutated (values
replaced by other JSON values, keys removed or added, pickles replaced by other text or by a payload) and generated
``config.yml`` documents (YAML with random ``!!python/...`` tags, payloads among them) never run anything, and are
either loaded or refused with a ``ValueError`` naming the file (an ``UnsafeFileError`` naming the entry or the tag).
"""

import base64
import json
import os
import pickle
import subprocess
import warnings
import zipfile
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cloudpickle
import pytest
import yaml
from hypothesis import event, given
from hypothesis import strategies as st
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from torch import nn

from sb3_course.common.safe_files import read_zoo_yaml
from sb3_course.common.safe_load import UnsafeFileError, safe_load


class Ran(BaseException):
    """Raised by anything that would run code: not an ``Exception``, so no ``except Exception`` can hide it."""


def tripwire(*args: Any, **kwargs: Any) -> None:
    raise Ran(f"ran {args!r}")


@contextmanager
def nothing_runs() -> Iterator[None]:
    """os.system, subprocess and the un-picklers raise ``Ran`` inside."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        for owner, name in ((os, "system"), (subprocess, "Popen"), (pickle, "loads"), (pickle, "load")):
            monkeypatch.setattr(owner, name, tripwire)
        monkeypatch.setattr(cloudpickle, "loads", tripwire)
        yield


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("properties")


class Payload:
    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return open, (self.marker, "w")


# ---- a saved zip's data JSON -----------------------------------------------------------------------------------------

# what each zip was saved by, and what it is loaded with (an off-policy model loaded to act: a buffer of 1)
SAVED: dict[str, tuple[type[BaseAlgorithm], dict[str, Any], dict[str, Any]]] = {
    "ppo": (PPO, dict(n_steps=16, batch_size=16, n_epochs=1, policy_kwargs=dict(net_arch=[8])), {}),
    "dqn": (DQN, dict(buffer_size=50, learning_starts=0, policy_kwargs=dict(net_arch=[8])), {"buffer_size": 1}),
}
# integers stay small: the property is about what runs and what is raised, not the sizes a zip may ask for
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-64, 64) | st.floats() | st.text(max_size=12),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=8), children, max_size=3),
    max_leaves=8,
)
mutation = st.one_of(
    st.tuples(st.just("replace"), st.integers(0, 99), st.integers(-1, 99), json_values),
    st.tuples(st.just("remove"), st.integers(0, 99), st.integers(-1, 99)),
    st.tuples(st.just("add"), st.text(min_size=1, max_size=12), json_values),
    st.tuples(st.just("pickle"), st.integers(0, 99), st.sampled_from(["payload", "text", "bytes"]), st.text(max_size=40)),
)


@pytest.fixture(scope="module")
def saved_zips(folder: Path) -> dict[str, Path]:
    zips = {}
    for name, (algo, kwargs, _) in SAVED.items():
        model = algo("MlpPolicy", "CartPole-v1", device="cpu", **kwargs)
        model.learn(32)
        model.save(folder / f"{name}.zip")
        zips[name] = folder / f"{name}.zip"
    return zips


def mutated(data: dict[str, Any], mutations: list[tuple], marker: Path) -> dict[str, Any]:
    """:return: ``data`` with the ``mutations`` applied (an index picks a key, -1 the entry itself)"""
    for kind, *args in mutations:
        keys = sorted(data)
        if kind == "add":
            data[args[0]] = args[1]
        elif kind == "pickle":
            pickled = [key for key in keys if isinstance(data[key], dict) and ":serialized:" in data[key]]
            if pickled:
                payload = {"payload": cloudpickle.dumps(Payload(marker)), "bytes": args[2].encode()}
                text = base64.b64encode(payload[args[1]]).decode() if args[1] in payload else args[2]
                data[pickled[args[0] % len(pickled)]][":serialized:"] = text
        elif keys:
            key = keys[args[0] % len(keys)]
            owner, name = (data, key)
            if isinstance(data[key], dict) and data[key] and args[1] >= 0:
                owner, name = data[key], sorted(data[key])[args[1] % len(data[key])]
            if kind == "remove":
                del owner[name]
            else:
                owner[name] = args[2]
    return data


@given(st.sampled_from(sorted(SAVED)), st.lists(mutation, min_size=1, max_size=4))
def test_safe_load_of_a_mutated_zip(saved_zips: dict[str, Path], folder: Path, name: str, mutations: list[tuple]) -> None:
    source, path, marker = saved_zips[name], folder / "mutated.zip", folder / "marker"
    with zipfile.ZipFile(source) as archive:
        data = mutated(json.loads(archive.read("data")), mutations, marker)
        with zipfile.ZipFile(path, "w") as out:
            for entry in archive.namelist():
                out.writestr(entry, json.dumps(data) if entry == "data" else archive.read(entry))
    try:
        with warnings.catch_warnings(), nothing_runs():
            warnings.simplefilter("ignore")
            model = safe_load(path, device="cpu", **SAVED[name][2])
    except UnsafeFileError as error:
        event("refused, naming the entry")
        assert f"Refusing {str(path)!r}: its entry '" in str(error)
    except ValueError as error:
        event("refused")
        assert str(path) in str(error)
    else:
        event("loaded")
        assert isinstance(model, BaseAlgorithm)
    assert not marker.exists()


# ---- config.yml ------------------------------------------------------------------------------------------------------

# tags the zoo writes (built), and others (refused): payloads, Python objects, modules, unknown local tags
ALLOWED_TAGS = ["!!python/tuple", "!!python/object/apply:collections.OrderedDict", "!!str", "!!int", "!!float", "!!set"]
ALLOWED_TAGS += ["!!bool", "!!null", "!!timestamp", "!!binary", "!!map", "!!seq", "!!omap"]
REFUSED_TAGS = [
    "!!python/object/apply:os.system", "!!python/object/apply:builtins.open", "!!python/object/new:subprocess.Popen",
    "!!python/object:argparse.Namespace", "!!python/name:os.system", "!!python/module:os", "!!python/bytes",
    "!!python/name:nosuch.module.X", "!!python/name:torch.nn.modules.nosuch.X", "!!python/object/apply:collections.Counter",
    "!custom",
]  # fmt: skip
CLASSES = ["!!python/name:torch.nn.modules.activation.ReLU ''", "!!python/name:torch.optim.adam.Adam ''"]
plain_scalars = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=False).map(repr),
    st.sampled_from(["true", "null", "~", "MlpPolicy", "lin_0.001", "2001-12-14", "''", ".inf", "1e-4"]),
    st.text(max_size=10).map(json.dumps),
)


def documents(tags: list[str], leaves: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    """YAML documents in flow style: scalars, lists and mappings, any node tagged with one of ``tags``."""

    def extend(children: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        lists = st.lists(children, max_size=3).map(lambda items: f"[{', '.join(items)}]")
        pairs = st.lists(st.tuples(st.text("abcxyz_", min_size=1, max_size=6), children), max_size=3)
        mappings = pairs.map(lambda items: "{" + ", ".join(f"{key}: {value}" for key, value in items) + "}")
        # the zoo's dump of an OrderedDict: a list of [key, value] pairs
        ordered = pairs.map(lambda items: f"[[{', '.join(f'[{key}, {value}]' for key, value in items)}]]")
        tagged = st.tuples(st.sampled_from(tags), lists | mappings | children).map(" ".join)
        return lists | mappings | tagged | ordered.map(lambda node: f"!!python/object/apply:collections.OrderedDict {node}")

    return st.recursive(leaves, extend, max_leaves=10)


def payloads(marker: Path) -> list[str]:
    return [f'!!python/object/apply:builtins.open ["{marker}", "w"]', f'!!python/object/apply:os.system ["touch {marker}"]']


@given(st.data())
def test_a_generated_config_yml_runs_nothing(folder: Path, data: st.DataObject) -> None:
    path, marker = folder / "config.yml", folder / "yml-marker"
    leaves = plain_scalars | st.sampled_from([*CLASSES, *payloads(marker)])
    unknown = "!!python/" + data.draw(st.text("abcXYZ09._:/", max_size=8))
    text = data.draw(documents([*ALLOWED_TAGS, *REFUSED_TAGS, unknown], leaves))
    path.write_text(text + "\n")
    try:
        with nothing_runs():
            read_zoo_yaml(path)
    except UnsafeFileError as error:
        event("refused, naming the tag")
        message = str(error)
        assert message.startswith(f"Refusing {str(path)!r}: its tag '") and message.split("'")[3] in text
    except ValueError as error:
        event("not YAML, or not a mapping")
        assert f"Invalid {str(path)!r}" in str(error)
    else:
        event("read")
    assert not marker.exists()


@given(st.data())
def test_config_yml_reads_as_the_zoo_reads_it(folder: Path, data: st.DataObject) -> None:
    """A document of the tags the zoo writes: read as ``yaml.UnsafeLoader`` reads it, or refused (a form no dump has)."""
    path = folder / "allowed.yml"
    text = data.draw(documents(ALLOWED_TAGS, plain_scalars | st.sampled_from(CLASSES)))
    path.write_text(text + "\n")
    try:
        with nothing_runs():
            content = read_zoo_yaml(path)
    except ValueError:
        event("refused")
    else:
        event("read")
        assert content == (yaml.load(text, Loader=yaml.UnsafeLoader) or {}), text


zoo_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text() | st.sampled_from([nn.ReLU, nn.Tanh]),
    lambda children: (
        st.lists(children, max_size=3)
        | st.lists(children, max_size=3).map(tuple)
        | st.dictionaries(st.text(max_size=8), children, max_size=3)
    ),
    max_leaves=8,
)


@given(st.dictionaries(st.text(max_size=12), zoo_values, max_size=6))
def test_what_the_zoo_dumps_reads_back(folder: Path, hyperparams: dict[str, Any]) -> None:
    """The zoo's ``yaml.dump`` of an ``OrderedDict`` (its config.yml / args.yml) reads back equal."""
    path = folder / "dumped.yml"
    saved = OrderedDict(sorted(hyperparams.items()))
    path.write_text(yaml.dump(saved))
    with nothing_runs():
        assert read_zoo_yaml(path) == saved
