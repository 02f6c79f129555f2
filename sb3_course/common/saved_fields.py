"""
The entries a SB3 zip's ``data`` holds only as pickles (gymnasium spaces, schedules), rebuilt from the plain JSON fields
SB3 writes beside each pickle (a space's bounds, a schedule's values; for a ``Dict`` or ``Tuple`` space, the ``repr``
of its sub-spaces, read back by a parser that evaluates nothing), for ``sb3_course.safe_load``; and the error that
refuses a saved file, naming what only un-pickling could rebuild.
"""

import ast
import importlib
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common import utils as sb3_utils

SERIALIZED = ":serialized:"
_NUMBER = r"[-+]?(?:inf|nan|(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)"
_SPACE_TYPE = re.compile(r"<class 'gymnasium\.spaces\.\w+\.(\w+)'>")
# the tokens of a space's repr: a quoted key, a number, a name (a space, a dtype, a keyword), a mark
_TOKEN = re.compile(
    rf"""\s*(?:(?P<text>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")|(?P<number>{_NUMBER})(?![\w.])|(?P<name>[A-Za-z_]\w*)"""
    r"|(?P<mark>\.\.\.|[()\[\]{},:=]))"
)
# the most values a saved space may hold, and the deepest it may nest (Dict / Tuple spaces in one another)
MAX_SPACE_VALUES = 2**27
MAX_SPACE_DEPTH = 16
_MAX_ARRAY_DEPTH = 64  # numpy's most dimensions
# schedules by the repr of their class: its pattern, and the class (rl_zoo3's ``lin_`` imported only if needed)
_SCHEDULES: dict[str, tuple[re.Pattern[str], Callable[..., Any]]] = {
    "ConstantSchedule": (re.compile(rf"ConstantSchedule\(val=({_NUMBER})\)"), sb3_utils.ConstantSchedule),
    "LinearSchedule": (
        re.compile(rf"LinearSchedule\(start=({_NUMBER}), end=({_NUMBER}), end_fraction=({_NUMBER})\)"),
        sb3_utils.LinearSchedule,
    ),
    "SimpleLinearSchedule": (
        re.compile(rf"SimpleLinearSchedule\(initial_value=({_NUMBER})\)"),
        lambda value: importlib.import_module("rl_zoo3.utils").SimpleLinearSchedule(value),
    ),
}


class UnsafeFileError(ValueError):
    """A saved file that could only be loaded by un-pickling (running) what it holds."""


def refuse(path: str | Path, key: str, why: str, fix: str | None = None) -> UnsafeFileError:
    """:return: the error that refuses ``path`` because of its entry ``key`` (one line)"""
    fix = fix or f"pass custom_objects={{{key.split('.')[0]!r}: ...}} to replace it"
    return UnsafeFileError(f"Refusing {str(path)!r}: its entry {key!r} {why}; {fix}, or use .load() on a file you trust")


def is_pickle(entry: Any) -> bool:
    return isinstance(entry, dict) and SERIALIZED in entry


def _numbers(path: Path, key: str, text: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """A numpy array from its ``str()``; a summarised one (``...``) only if every value shown is the same."""
    left = re.sub(rf"{_NUMBER}|\.\.\.|[\[\]\s,]", "", str(text))
    tokens = re.findall(_NUMBER, str(text))
    summarised = "..." in str(text) and len(set(tokens)) == 1
    if left or not tokens or (len(tokens) != int(np.prod(shape)) and not summarised):
        raise refuse(path, key, f"holds bounds that cannot be read back ({str(text)[:40]!r})", "pass env=")
    kind = int if dtype.kind in "iu" else float
    values = [kind(token) for token in tokens]
    return np.full(shape, values[0], dtype=dtype) if summarised else np.array(values, dtype=dtype).reshape(shape)


def plain_space(path: Path, key: str, entry: Any) -> spaces.Space:
    """
    A gymnasium space from the plain fields SB3 stores beside it: Discrete / Box / MultiDiscrete / MultiBinary from
    their fields, Dict / Tuple from the ``repr`` of their sub-spaces (which may be Dict / Tuple spaces too).
    """
    match = _SPACE_TYPE.fullmatch(str(entry.get(":type:", ""))) if is_pickle(entry) else None
    kind = match.group(1) if match else ""
    if kind in ("Dict", "Tuple"):
        return _composite_space(path, key, kind, entry)
    if kind not in ("Discrete", "Box", "MultiDiscrete", "MultiBinary"):
        saved_type = entry.get(":type:") if is_pickle(entry) else type(entry).__name__
        raise refuse(path, key, f"is a {saved_type} space, rebuilt only from the env", "pass env=")
    try:
        dtype, shape = np.dtype(str(entry["dtype"])), _shape(entry["_shape"])
        if dtype.kind not in "iuf":
            raise ValueError(f"dtype {dtype}")
        if kind == "Discrete":
            return spaces.Discrete(int(entry["n"]), start=int(entry["start"]), dtype=dtype)  # type: ignore[call-overload]
        if kind == "MultiBinary":
            return spaces.MultiBinary(int(entry["n"]) if isinstance(entry["n"], str) else entry["n"])
        first, second = ("low", "high") if kind == "Box" else ("nvec", "start")
        arrays = [_numbers(path, key, entry[field], shape, dtype) for field in (first, second)]
    except (KeyError, TypeError, ValueError, AssertionError, OverflowError) as error:  # (gymnasium asserts)
        if isinstance(error, UnsafeFileError):
            raise
        raise refuse(path, key, f"has unreadable plain fields ({error})", "pass env=") from error
    if kind == "Box":
        return spaces.Box(arrays[0], arrays[1], shape, dtype)  # type: ignore[arg-type]
    return spaces.MultiDiscrete(arrays[0], dtype=dtype, start=arrays[1])


def _shape(sizes: Any) -> tuple[int, ...]:
    """A space's shape, of at most ``MAX_SPACE_VALUES`` values (a crafted zip could ask for any amount of memory)."""
    if not isinstance(sizes, (list, tuple)):
        raise ValueError(f"shape {sizes!r}: expected a list of sizes")
    shape = tuple(int(size) for size in sizes)
    if any(size < 0 for size in shape) or np.prod(shape, dtype=float) > MAX_SPACE_VALUES:
        raise ValueError(f"shape {shape}: expected sizes >= 0, at most {MAX_SPACE_VALUES} values in all")
    return shape


def _composite_space(path: Path, key: str, kind: str, entry: dict[str, Any]) -> spaces.Space:
    """A Dict / Tuple space from its ``spaces`` field: the ``str`` of its dict / tuple of sub-spaces."""
    text = entry.get("spaces")
    if isinstance(text, (list, dict)) and not text:
        text = "{}" if kind == "Dict" else "()"  # (SB3 writes an empty dict or tuple of sub-spaces as JSON)
    reader = _SpaceReader(path, key, text)
    space: spaces.Space
    if kind == "Dict":
        reader.take("{")
        space = spaces.Dict(reader.keyed_items("}", 1))  # (pairs: kept in their order)
    else:
        reader.take("(")
        space = spaces.Tuple(reader.items(")", 1))
    reader.end()
    return space


class _SpaceReader:
    """
    A recursive-descent reader of the ``repr`` gymnasium gives a space, e.g. ``Dict('pos': Box(-1.0, [1. 2.], (2,),
    float32), 'id': Discrete(3, start=1))``: it knows only Dict, Tuple, the spaces of :data:`SPACE_READERS` and
    numbers, and evaluates nothing (a quoted key is read by ``ast.literal_eval``, which reads only literals).
    """

    def __init__(self, path: Path, key: str, text: Any):
        self.path, self.key, self.text = path, key, str(text)
        self.at = 0  # where the next token starts (or the blanks before it)

    def error(self, position: int, why: str) -> UnsafeFileError:
        """:return: the refusal, naming where in the text it stopped"""
        where = self.text[position : position + 40]
        return refuse(self.path, self.key, f"holds sub-spaces that {why} (at {where!r})", "pass env=")

    def peek(self) -> tuple[str, str, int, int]:
        """:return: the next token: its kind (a group of ``_TOKEN``, or ``"end"``), its text, where it starts and ends"""
        match = _TOKEN.match(self.text, self.at)
        if match is None or match.lastgroup is None:
            position = len(self.text) - len(self.text[self.at :].lstrip())
            return ("end", "", position, position) if position == len(self.text) else ("?", "", position, position)
        return match.lastgroup, match.group(match.lastgroup), match.start(match.lastgroup), match.end()

    def take(self, mark: str | None = None, kind: str = "mark") -> str:
        """:return: the next token, which must be ``mark`` (or of ``kind``)"""
        token_kind, text, position, end = self.peek()
        if token_kind != kind or mark not in (None, text):
            raise self.error(position, f"cannot be read back: expected {mark or kind}")
        self.at = end
        return text

    def accept(self, mark: str) -> bool:
        """Take the next token if it is ``mark``."""
        kind, text, _, end = self.peek()
        if (kind, text) == ("mark", mark):
            self.at = end
        return (kind, text) == ("mark", mark)

    def end(self) -> None:
        self.take(kind="end")

    def items(self, close: str, depth: int) -> list[spaces.Space]:
        """The spaces of a Tuple, separated by commas (one may trail, as in ``(Discrete(2),)``), up to ``close``."""
        found: list[spaces.Space] = []
        while not self.accept(close):
            if found:
                self.take(",")
                if self.accept(close):
                    break
            found.append(self.space(depth))
        return found

    def keyed_items(self, close: str, depth: int) -> list[tuple[str, spaces.Space]]:
        """The ``'key': space`` pairs of a Dict up to ``close``, in their order (the order of the policy's inputs)."""
        found: dict[str, spaces.Space] = {}
        while not self.accept(close):
            if found:
                self.take(",")
            position = self.peek()[2]
            name = self.take(kind="text")
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # (an invalid escape is a SyntaxWarning)
                    name = ast.literal_eval(name)
            except (ValueError, SyntaxError) as error:
                raise self.error(position, f"cannot be read back ({error})") from error
            if name in found:
                raise self.error(position, f"cannot be read back: key {name!r} twice")
            self.take(":")
            found[name] = self.space(depth)
        return list(found.items())

    def space(self, depth: int) -> spaces.Space:
        """One space, ``Name(arguments)``, ``depth`` Dict / Tuple spaces deep."""
        position = self.peek()[2]
        name = self.take(kind="name")
        if depth > MAX_SPACE_DEPTH:
            raise self.error(position, f"nest deeper than {MAX_SPACE_DEPTH} levels")
        self.take("(")
        if name == "Dict":
            return spaces.Dict(self.keyed_items(")", depth + 1))
        if name == "Tuple":
            return spaces.Tuple(self.items(")", depth + 1))
        if name not in SPACE_READERS:
            raise self.error(position, f"include a {name} space, rebuilt only from the env")
        values: list[Any] = []
        keywords: dict[str, Any] = {}
        while not self.accept(")"):
            if values or keywords:
                self.take(",")
            at, value = self.peek()[2], self.value(1)
            if isinstance(value, str) and not isinstance(value, _Number) and self.accept("="):
                if value in keywords:
                    raise self.error(at, f"cannot be read back: {value}= twice")
                keywords[value] = self.value(1)
            else:
                values.append(value)
        try:
            with np.errstate(over="raise"):
                return SPACE_READERS[name](*values, **keywords)
        except (TypeError, ValueError, AssertionError, ArithmeticError, IndexError) as error:  # (gymnasium asserts)
            raise self.error(position, f"cannot be read back ({type(error).__name__}: {error})") from error

    def value(self, depth: int) -> Any:
        """
        An argument: a number (kept as its text), a name (a dtype), a ``(...)`` shape or a numpy array ``[...]``
        (nested lists, ``depth`` deep; numpy separates the values with spaces, a tuple with commas).
        """
        kind, text, position, self.at = self.peek()
        if kind in ("number", "name"):
            return _Number(text) if kind == "number" else text
        close = {"(": ")", "[": "]"}.get(text) if kind == "mark" else None
        if close is None or depth > _MAX_ARRAY_DEPTH:
            raise self.error(position, "cannot be read back: expected a number, a name, a shape or an array")
        found: list[Any] = []
        while not self.accept(close):
            if found and close == ")":
                self.take(",")
                if self.accept(close):
                    break
            if self.peek()[:2] == ("mark", "..."):
                raise self.error(self.peek()[2], "hold bounds numpy summarised with '...'")
            found.append(self.value(depth + 1))
        return tuple(found) if close == ")" else found


class _Number(str):
    """A number as written (converted once the dtype it belongs to is known)."""


def _array(value: Any, dtype: np.dtype, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A number (filling ``shape``) or nested lists of numbers (of ``shape`` if given) as an array of ``dtype``."""
    kind = int if dtype.kind in "iu" else float

    def converted(item: Any) -> Any:
        if isinstance(item, list):
            return [converted(value) for value in item]
        if not isinstance(item, _Number):
            raise ValueError(f"expected a number, got {item!r}")
        return kind(item)

    if not isinstance(value, (list, _Number)):
        raise ValueError(f"expected a number or an array, got {value!r}")
    if isinstance(value, _Number):
        return np.full(() if shape is None else shape, kind(value), dtype=dtype)
    array = np.array(converted(value), dtype=dtype)
    if shape is not None and array.shape != shape:
        raise ValueError(f"bounds of shape {array.shape}, not {shape}")
    return array


def _dtype(name: Any, kinds: str) -> np.dtype:
    """:return: the dtype a name gives, which must be of one of ``kinds`` (numpy's letters, e.g. ``"iuf"``)"""
    dtype = np.dtype(name) if isinstance(name, str) and not isinstance(name, _Number) else None
    if dtype is None or dtype.kind not in kinds:
        raise ValueError(f"dtype {name}")
    return dtype


def _box(low: Any, high: Any, shape: Any, dtype: Any) -> spaces.Box:
    """``Box(low, high, shape, dtype)``, each bound a number (all the same) or the array."""
    box_dtype, box_shape = _dtype(dtype, "iuf"), _shape(shape)
    return spaces.Box(_array(low, box_dtype, box_shape), _array(high, box_dtype, box_shape), box_shape, box_dtype)


def _integer(value: Any) -> int:
    if not isinstance(value, _Number):
        raise ValueError(f"expected an integer, got {value!r}")
    return int(value)


def _discrete(n: Any, start: Any = None, dtype: Any = "int64") -> spaces.Discrete:
    """``Discrete(n, start=..., dtype=...)``"""
    return spaces.Discrete(_integer(n), start=0 if start is None else _integer(start), dtype=_dtype(dtype, "iu"))  # type: ignore[call-overload]


def _multi_discrete(nvec: Any, start: Any = None) -> spaces.MultiDiscrete:
    """``MultiDiscrete(nvec, start=...)`` (its repr keeps no dtype: gymnasium's default, int64)."""
    vector = _array(nvec, np.dtype(np.int64))
    first = np.zeros_like(vector) if start is None else _array(start, vector.dtype, vector.shape)
    return spaces.MultiDiscrete(vector, start=first)


def _multi_binary(n: Any) -> spaces.MultiBinary:
    """``MultiBinary(n)``, ``n`` a number or a shape."""
    return spaces.MultiBinary(_integer(n) if isinstance(n, _Number) else _shape(n))


# the spaces a Dict / Tuple may hold, by their name in ``repr``, each built from the arguments its repr shows
SPACE_READERS: dict[str, Callable[..., spaces.Space]] = {
    "Box": _box,
    "Discrete": _discrete,
    "MultiDiscrete": _multi_discrete,
    "MultiBinary": _multi_binary,
}


def schedule(path: Path, key: str, entry: dict[str, Any]) -> Any:
    """A schedule from its plain fields: SB3's Constant / Linear / FloatSchedule, rl_zoo3's SimpleLinearSchedule."""
    kind = str(entry.get(":type:", ""))
    name = kind.rpartition(".")[2].rstrip("'>")
    fields = {
        "ConstantSchedule": f"ConstantSchedule(val={entry.get('val')})",
        "LinearSchedule": f"LinearSchedule(start={entry.get('start')}, end={entry.get('end')}, "
        f"end_fraction={entry.get('end_fraction')})",
        "SimpleLinearSchedule": f"SimpleLinearSchedule(initial_value={entry.get('initial_value')})",
        "FloatSchedule": str(entry.get("value_schedule", "")),  # the repr of the schedule it wraps
    }
    module = kind[len("<class '") :].rpartition(".")[0]
    if module not in ("stable_baselines3.common.utils", "rl_zoo3.utils") or name not in fields:
        raise refuse(path, key, f"is a pickled {kind}")
    for pattern, schedule_class in _SCHEDULES.values():
        match = pattern.fullmatch(fields[name])
        if match is not None:
            schedule = schedule_class(*(float(value) for value in match.groups()))
            return sb3_utils.FloatSchedule(schedule) if name == "FloatSchedule" else schedule
    raise refuse(path, key, f"is a schedule stored only as a pickle ({fields[name][:60]!r})")
