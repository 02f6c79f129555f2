"""
The random state of a run saved with the model, so that a run saved and loaded in the middle of training goes on
with the random numbers it would have drawn: SB3's ``load()`` re-seeds every generator with the saved seed
(``_setup_model`` calls ``set_random_seed``), so the resumed run would replay the draws of the run's start.
"""

import io
import random
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback

#: the key of the random state in the zip's ``data`` (plain JSON)
RANDOM_STATE = "_random_state"


def _bytes_to_hex(state: th.Tensor) -> str:
    return bytes(state.tolist()).hex()


def _hex_to_bytes(text: str) -> th.Tensor:
    return th.tensor(list(bytes.fromhex(text)), dtype=th.uint8)


def _plain(value: Any) -> Any:
    """A bit generator's state as JSON (the key of a ``MT19937`` is a numpy array: a list)."""
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    return value.tolist() if isinstance(value, (np.ndarray, np.generic)) else value


def get_random_state(action_space_rng: np.random.Generator) -> dict[str, Any]:
    """
    :param action_space_rng: the generator of the model's action space (``action_space.np_random``)
    :return: the state of every generator a run draws from, as plain JSON: numpy's and ``random``'s global ones, the
        action space's, torch's CPU one (and CUDA's, when there is one) as hex strings of their bytes (a list of
        5056 ints, one a line in the zip's indented, uncompressed ``data``, would be several times larger)
    """
    _, key, pos, has_gauss, cached_gaussian = np.random.get_state(legacy=True)
    version, internal, gauss_next = random.getstate()
    state = {
        "numpy": {
            "key": np.asarray(key).tolist(),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": cached_gaussian,
        },
        "random": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
        "action_space": _plain(action_space_rng.bit_generator.state),
        "torch": _bytes_to_hex(th.get_rng_state()),
    }
    if th.cuda.is_available() and th.cuda.is_initialized():
        state["cuda"] = [_bytes_to_hex(cuda_state) for cuda_state in th.cuda.get_rng_state_all()]
    return state


def set_random_state(state: Any, action_space_rng: np.random.Generator) -> None:
    """
    Put back the generators' state of :func:`get_random_state` (CUDA's only when this machine has as many GPUs).

    :param state: the state, as read from a zip (checked: a malformed one raises before any generator is changed)
    :param action_space_rng: the generator of the model's action space
    :raises ValueError: naming the field, when ``state`` is not such a state
    """
    try:
        numpy_state, random_state = state["numpy"], state["random"]
        key = np.array(numpy_state["key"], dtype=np.int64)
        if key.shape != (624,) or key.min() < 0 or key.max() >= 2**32:
            raise ValueError("numpy's key is not 624 unsigned 32-bit words")
        # (numpy takes any position, and would read past the key)
        if type(numpy_state["pos"]) is not int or not 0 <= numpy_state["pos"] <= 624 or numpy_state["has_gauss"] not in (0, 1):
            raise ValueError(f"numpy's position {numpy_state['pos']!r} is not in [0, 624] or has_gauss not 0 or 1")
        numpy_rng = np.random.RandomState()
        numpy_rng.set_state(
            ("MT19937", key.astype(np.uint32), numpy_state["pos"], numpy_state["has_gauss"], numpy_state["cached_gaussian"])
        )
        random_rng = random.Random()
        random_rng.setstate((random_state["version"], tuple(random_state["internal"]), random_state["gauss_next"]))
        space_rng = np.random.Generator(type(action_space_rng.bit_generator)())
        space_rng.bit_generator.state = state["action_space"]
        torch_state = _hex_to_bytes(state["torch"])
        th.Generator().set_state(torch_state)  # (checks it)
        cuda_states = [_hex_to_bytes(text) for text in state.get("cuda", [])]
        restore_cuda = bool(cuda_states) and th.cuda.is_available() and th.cuda.device_count() == len(cuda_states)
        if restore_cuda and any(
            new.shape != old.shape for new, old in zip(cuda_states, th.cuda.get_rng_state_all(), strict=True)
        ):
            raise ValueError("CUDA's states are not the size of this machine's")
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError, RuntimeError) as error:
        raise ValueError(
            f"Invalid {RANDOM_STATE}: expected the random state a model saves (numpy, random, action_space, torch): "
            f"{type(error).__name__}: {error}"
        ) from error
    np.random.set_state(numpy_rng.get_state())
    random.setstate(random_rng.getstate())
    action_space_rng.bit_generator.state = space_rng.bit_generator.state
    th.set_rng_state(torch_state)
    if restore_cuda:
        th.cuda.set_rng_state_all(cuda_states)


class SavesRandomState(BaseAlgorithm):
    """
    A mixin, first in an algorithm's bases: ``save()`` stores the random state (:func:`get_random_state`, plain JSON
    in the zip's ``data``, never pickled) and the first ``learn(..., reset_num_timesteps=False)`` after ``load()``
    puts it back before the rollout starts. Then ``learn(n / 2)``, ``save``, ``load(path, env=env,
    force_reset=False)``, ``learn(n / 2, reset_num_timesteps=False)`` is ``learn(n)`` bit for bit (constant schedules;
    ``force_reset=False`` keeps the env's current episode, SB3 #597). A ``learn()`` that resets the counters starts a
    new run: the state is dropped, the generators keep the seed ``load()`` set. A zip saved without the state loads
    and trains as with SB3.
    """

    def save(
        self, path: str | Path | io.BufferedIOBase, exclude: Iterable[str] | None = None, include: Iterable[str] | None = None
    ) -> None:
        # a loaded state not yet put back is this run's (the generators now hold the seed load() set)
        pending = RANDOM_STATE in self.__dict__
        if not pending:
            self.__dict__[RANDOM_STATE] = get_random_state(self.action_space.np_random)
        try:
            super().save(path, exclude, include)
        finally:
            if not pending:
                del self.__dict__[RANDOM_STATE]

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        self._restore_random_state(reset_num_timesteps)
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _restore_random_state(self, reset_num_timesteps: bool) -> None:
        """
        The start of a ``learn()`` (before the env is reset, if it is): put back the state ``load()`` read, once.

        :param reset_num_timesteps: the ``learn()`` starts a new run: the state is dropped instead
        """
        state = self.__dict__.pop(RANDOM_STATE, None)
        if state is None or reset_num_timesteps:
            return
        set_random_state(state, self.action_space.np_random)
        if self._last_obs is not None and self.env is not None:
            # the seeds load() gave the env for its next reset: it is not reset, its episode goes on
            self.env.unwrapped._reset_seeds()
