"""
Nothing lost on Ctrl-C: SB3's ``learn()`` has no ``finally``, so a ``KeyboardInterrupt`` (or any error) in the middle
of training would skip ``on_training_end()`` and every callback that writes at the end (the dataset recorder) would
lose what it holds. Here:

* :func:`closes_callbacks_on_error` wraps an algorithm's ``learn()``: on any exception it calls ``close()`` on every
  callback given to it that has one, whatever its place in a list, a ``CallbackList`` or an ``EventCallback``, then
  re-raises;
* :data:`critical_section`: a block that a SIGINT does not cut in the middle (the signal acts when the block ends),
  for the few lines that keep a recording consistent; a SIGINT first closes the recorders registered in
  ``critical_section.open_recorders``, so that a stock SB3 ``learn()`` (not wrapped) loses nothing either;
* :func:`atomic_path`: a file written to a temporary file in the same folder, then renamed over the target
  (``os.replace``): a reader sees the old file or the new one, never half of one.
"""

import functools
import inspect
import os
import signal
import threading
import uuid
import warnings
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, TypeVar

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["atomic_path", "close_callbacks", "closes_callbacks_on_error", "critical_section", "defer_sigint", "walk_callbacks"]

Learn = TypeVar("Learn", bound=Callable[..., Any])


class _CriticalSection:
    """
    ``with critical_section:``: a SIGINT received inside the block (once :func:`defer_sigint` is installed) acts when
    the outermost block ends, as the handler it replaced would have acted (``KeyboardInterrupt`` by default).
    Cheap enough for every env step (an increment), re-entrant; it counts in the main thread only, where Python runs
    signal handlers (a block in another thread defers nothing).
    """

    def __init__(self) -> None:
        self.depth = 0
        self.pending: tuple[int, FrameType | None] | None = None
        self.previous_handler: Callable[[int, FrameType | None], Any] | None = None
        self._main_thread = threading.main_thread().ident
        # what a SIGINT closes before it acts: the recorders of a stock learn(), which has no finally
        self.open_recorders: weakref.WeakSet[Any] = weakref.WeakSet()

    def __enter__(self) -> None:
        if threading.get_ident() == self._main_thread:
            self.depth += 1

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        if threading.get_ident() != self._main_thread:
            return
        self.depth -= 1
        if self.depth == 0 and self.pending is not None:
            (signum, frame), self.pending = self.pending, None
            self._interrupt(signum, frame)

    def handle(self, signum: int, frame: FrameType | None) -> None:
        """The SIGINT handler: act now outside a critical section, at its end inside one."""
        if self.depth > 0:
            self.pending = (signum, frame)
            return
        self._interrupt(signum, frame)

    def _interrupt(self, signum: int, frame: FrameType | None) -> None:
        # the open recorders write what they hold first (a failing one is a warning), then the old handler acts
        for recorder in list(self.open_recorders):
            self.open_recorders.discard(recorder)
            try:
                recorder.close()
            except Exception as error:
                warnings.warn(f"{type(recorder).__name__}.close() failed at the interrupt: {error!r}", stacklevel=2)
        assert self.previous_handler is not None
        self.previous_handler(signum, frame)


critical_section = _CriticalSection()


def defer_sigint() -> None:
    """
    Install the SIGINT handler of :data:`critical_section`, wrapping the current one (which it calls, now or at the
    end of the critical section): outside a critical section nothing changes. Idempotent; does nothing outside the
    main thread, or when SIGINT is ignored or not handled by Python.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    current = signal.getsignal(signal.SIGINT)
    if current == critical_section.handle or not callable(current):
        return
    critical_section.previous_handler = current
    signal.signal(signal.SIGINT, critical_section.handle)


def _is_callback_list(value: Any) -> bool:
    """:return: whether ``value`` is a list or tuple of callbacks (judged by its first item: a cheap test)"""
    return isinstance(value, (list, tuple)) and len(value) > 0 and isinstance(value[0], BaseCallback)


def walk_callbacks(callback: Any) -> Iterator[BaseCallback]:
    """
    Every callback of a ``MaybeCallback``, each once: the items of a list, the ``callbacks`` of a ``CallbackList``
    and the callbacks held by another (``EvalCallback(callback_on_new_best=...)``, ``EveryNTimesteps``), at any depth.

    :param callback: what ``learn(callback=...)`` takes (None, a callback, a list of them, a function)
    """
    seen: set[int] = set()
    stack = [callback]
    while stack:
        item = stack.pop()
        if isinstance(item, (list, tuple)):
            stack.extend(reversed(item))
        elif isinstance(item, BaseCallback) and id(item) not in seen:
            seen.add(id(item))
            yield item
            # the callbacks it holds, alone or in a list (its parent too: already seen, or a sibling's holder)
            children = [value for value in vars(item).values() if isinstance(value, BaseCallback) or _is_callback_list(value)]
            stack.extend(reversed(children))


def close_callbacks(callback: Any) -> None:
    """
    Call ``close()`` on every callback of ``callback`` that has one (see :func:`walk_callbacks`), each once. A SIGINT
    waits until all are closed; a ``close()`` that fails is reported as a warning and the others are still closed.

    :param callback: what ``learn(callback=...)`` takes
    """
    defer_sigint()
    with critical_section:
        for item in walk_callbacks(callback):
            close = getattr(item, "close", None)
            if not callable(close):
                continue
            try:
                close()
            except Exception as error:
                warnings.warn(f"{type(item).__name__}.close() failed: {error!r}", stacklevel=2)


def closes_callbacks_on_error(learn: Learn) -> Learn:
    """
    Decorate an algorithm's ``learn()``: when it raises (``KeyboardInterrupt`` included), close the callbacks it was
    given (:func:`close_callbacks`), then re-raise. A recorder's dataset then holds every step finished before.

    :param learn: the ``learn(self, total_timesteps, callback=None, ...)`` method
    :return: the same method, closing its callbacks on error
    """
    signature = inspect.signature(learn)

    @functools.wraps(learn)
    def learn_closing_callbacks(*args: Any, **kwargs: Any) -> Any:
        try:
            return learn(*args, **kwargs)
        except BaseException:
            try:
                callback = signature.bind(*args, **kwargs).arguments.get("callback")
            except TypeError:  # learn() itself refused its arguments: nothing started
                callback = None
            close_callbacks(callback)
            raise

    return learn_closing_callbacks  # type: ignore[return-value]


def _final_path(path: str | os.PathLike[str], suffix: str | None) -> Path:
    """:return: the file SB3's ``open_path`` writes for ``path``: with ``.suffix`` added when it has none"""
    path = Path(path)
    return path.with_name(f"{path.name}.{suffix}") if suffix and path.suffix == "" else path


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """
    A temporary path to write ``path`` to, in the same folder (hidden, with a suffix so that SB3 adds none): renamed
    over ``path`` (``os.replace``) when the block ends normally, removed when it raises.

    :param path: the file to write (folders created as needed)
    :param suffix: the suffix SB3 adds to a path without one (``"zip"`` for a model, ``"pkl"`` for a buffer)
    :return: the temporary path (not created: the writer creates it)
    """
    final = _final_path(path, suffix)
    final.parent.mkdir(parents=True, exist_ok=True)
    # created by the writer (with the usual permissions), hidden, unique to this process and call
    temporary = final.with_name(f".{final.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield temporary
        with open(temporary, "rb+") as file:
            os.fsync(file.fileno())
        os.replace(temporary, final)
    finally:
        if temporary.exists():
            temporary.unlink()
