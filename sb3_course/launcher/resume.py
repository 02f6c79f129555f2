"""
``sb3-course train`` around the zoo's ``train``: nothing lost on Ctrl-C, and ``-i model.zip --resume`` continues a
run instead of starting a new one.

* Ctrl-C (or any error) during training closes every callback that has a ``close()`` (the dataset recorder), wherever
  it is in the list: the zoo itself only closes the first one (``ExperimentManager.learn``). The zoo then saves the
  model as usual; every model, replay buffer and ``VecNormalize`` file is written to a temporary file in the same
  folder and renamed over the target (``os.replace``), so none is ever half-written.
* ``--resume`` (with ``-i model.zip``) continues the run where it stopped: ``num_timesteps``, the learning-rate and
  exploration schedules (``learn(reset_num_timesteps=False)``), what the zip holds (REINFORCE's ``mean_baseline``,
  FQI's ``_n_iterations``), the replay buffer the zoo saved beside it (``--save-replay-buffer``), the log folder of
  ``model.zip`` (no new ``env_N+1`` folder: the monitor files and ``evaluations.npz`` are appended to) and the
  tensorboard run. As in SB3, ``-n N`` is the number of additional steps (the schedules then stretch over the old
  steps plus N); without ``-n``, the steps the zip still has to do (a run stopped early finishes its plan).
* ``-i model.zip`` (with or without ``--resume``) reads what it continues without running anything: the zip with
  ``sb3_course.safe_load``, the ``replay_buffer.pkl`` and ``vecnormalize.pkl`` beside it with a restricted unpickler
  (:mod:`sb3_course.common.safe_files`); ``--trust-pickle`` loads them with the zoo's own loads, which un-pickle them.
"""

import argparse
import functools
import json
import os
import warnings
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

import numpy as np

from sb3_course.common.interrupt import atomic_path, close_callbacks, walk_callbacks
from sb3_course.launcher.zoo import patched

__all__ = ["RESUME_HELP", "TRUST_PICKLE", "safe_training"]

TRUST_PICKLE = "--trust-pickle"
RESUME_HELP = """
{prog} also takes:
  --resume              with -i MODEL.zip: continue that run (num_timesteps, learning-rate and exploration schedules,
                        the replay_buffer.pkl beside it) and log into its folder instead of a new one; -n N then means
                        N more steps (default: the steps it has left)
  --trust-pickle        with -i MODEL.zip: load it, its replay_buffer.pkl and vecnormalize.pkl with the zoo's loads,
                        which un-pickle them (running what they hold); by default they are read without un-pickling
                        anything, and a file that needs it is refused"""


def _atomic(save: Callable[..., Any], suffix: str | None) -> Callable[..., Any]:
    """
    ``save(self, path, ...)`` writing to a temporary file beside ``path``, renamed over it when complete.

    :param save: SB3's method (``BaseAlgorithm.save``, ``save_replay_buffer``, ``VecNormalize.save``)
    :param suffix: the suffix SB3 adds to a path without one (None: it adds none)
    """

    @functools.wraps(save)
    def atomic_save(self: Any, path: Any, *args: Any, **kwargs: Any) -> Any:
        if not isinstance(path, (str, os.PathLike)) or os.path.isdir(path):  # a file object; SB3's folder rule
            return save(self, path, *args, **kwargs)
        with atomic_path(path, suffix) as temporary:
            return save(self, temporary, *args, **kwargs)

    return atomic_save


def _learn_closing_callbacks(zoo_learn: Callable[..., None], resume: bool) -> Callable[..., None]:
    """
    ``ExperimentManager.learn`` whose ``model.learn`` closes all the callbacks when it raises (the zoo then catches
    a ``KeyboardInterrupt`` and saves), and with ``resume`` continues the model's ``num_timesteps``.
    """

    def learn(self: Any, model: Any) -> None:
        model_learn = type(model).learn

        def learn_closing(model: Any, total_timesteps: int, **kwargs: Any) -> Any:
            if resume:
                kwargs["reset_num_timesteps"] = False  # total_timesteps is then counted from num_timesteps
            try:
                return model_learn(model, total_timesteps, **kwargs)
            except BaseException:
                close_callbacks(self.callbacks)
                raise

        # on the class: an attribute of the model would be saved in its zip
        with patched(type(model), "learn", learn_closing):
            zoo_learn(self, model)

    return learn


def _monitor_t_start(filename: str | None) -> float | None:
    """:return: the ``t_start`` of the header of the monitor file ``Monitor(filename=...)`` writes, if it exists"""
    from stable_baselines3.common.monitor import Monitor

    if filename is None:
        return None
    if not filename.endswith(Monitor.EXT):
        filename = os.path.join(filename, Monitor.EXT) if os.path.isdir(filename) else f"{filename}.{Monitor.EXT}"
    try:
        with open(filename) as file:
            return float(json.loads(file.readline().removeprefix("#"))["t_start"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _appending_monitor(monitor_init: Callable[..., None]) -> Callable[..., None]:
    """``Monitor.__init__`` appending to an existing monitor file, its times counted from that file's start."""

    def __init__(self: Any, env: Any, filename: str | None = None, *args: Any, **kwargs: Any) -> None:
        t_start = _monitor_t_start(filename)
        if t_start is not None:
            kwargs["override_existing"] = False
        monitor_init(self, env, filename, *args, **kwargs)
        if t_start is not None:
            self.t_start = t_start  # the episodes' "t" go on from those of the first run

    return __init__


def _continue_evaluations(callbacks: list[Any]) -> None:
    """Give each ``EvalCallback`` the evaluations its ``evaluations.npz`` holds: it appends to them, best reward kept."""
    from stable_baselines3.common.callbacks import EvalCallback

    for callback in walk_callbacks(callbacks):
        if not isinstance(callback, EvalCallback) or callback.log_path is None:
            continue
        try:
            with np.load(f"{callback.log_path}.npz") as saved:
                timesteps, results, lengths = saved["timesteps"], saved["results"], saved["ep_lengths"]
        except (OSError, KeyError, ValueError):
            continue
        if results.ndim != 2 or results.shape[1] != callback.n_eval_episodes:
            continue  # another number of episodes per evaluation: the zoo's plots need one
        callback.evaluations_timesteps = [int(step) for step in timesteps]
        callback.evaluations_results = [list(row) for row in results]
        callback.evaluations_length = [list(row) for row in lengths]
        callback.best_mean_reward = float(np.max(np.mean(results, axis=1)))


def _steps_to_resume(manager: Any, model: Any) -> int:
    """:return: ``-n`` (additional steps), else the steps the loaded model has left of its planned total"""
    if manager.args.n_timesteps > 0:
        return int(manager.args.n_timesteps)
    planned = int(getattr(model, "_total_timesteps", 0))
    if planned <= model.num_timesteps:
        raise ValueError(
            f"Invalid --resume of {manager.trained_agent!r}: it has done the {planned} steps it was trained "
            f"for (num_timesteps={model.num_timesteps}); expected -n N to train N more"
        )
    return planned - model.num_timesteps


def _resuming_load(zoo_load: Callable[..., Any]) -> Callable[..., Any]:
    """``ExperimentManager._load_pretrained_agent`` that also sets the steps to train and the evaluations to extend."""

    def _load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        model = zoo_load(self, hyperparams, env)
        self.n_timesteps = _steps_to_resume(self, model)
        # the buffer it loaded, saved again with the model: the folder stays one consistent checkpoint
        if os.path.exists(os.path.join(self.save_path, "replay_buffer.pkl")):
            self.save_replay_buffer = True
        elif getattr(model, "replay_buffer", None) is not None:
            warnings.warn(
                f"No replay_buffer.pkl beside {self.trained_agent}: the replay buffer starts empty "
                "(train with --save-replay-buffer to keep it)"
            )
        _continue_evaluations(self.callbacks)
        print(f"Resuming at num_timesteps={model.num_timesteps} for {self.n_timesteps} more steps, in {self.save_path}")
        return model

    return _load_pretrained_agent


def _safe_pretrained_load(zoo_load: Callable[..., Any]) -> Callable[..., Any]:
    """``ExperimentManager._load_pretrained_agent`` loading the ``-i`` zip with ``safe_load`` (nothing un-pickled)."""
    import rl_zoo3.exp_manager
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import safe_load

    def _load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        algo_class = ALGOS[self.algo]

        class _SafeLoad(algo_class):  # type: ignore[misc,valid-type]
            @classmethod
            def load(cls, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None, **kwargs: Any) -> Any:
                return safe_load(path, env, device, algo_class, custom_objects, **kwargs)

        with patched(rl_zoo3.exp_manager, "ALGOS", {**ALGOS, self.algo: _SafeLoad}):
            return zoo_load(self, hyperparams, env)

    return _load_pretrained_agent


def _in_model_folder(zoo_init: Callable[..., None]) -> Callable[..., None]:
    """``ExperimentManager.__init__`` logging into the folder of the model it continues (not a new ``env_N+1``)."""

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        zoo_init(self, *args, **kwargs)
        self.save_path = os.path.dirname(self.trained_agent) or "."
        self.params_path = os.path.join(self.save_path, self.env_name)

    return __init__


def _check_resume(argv: list[str]) -> None:
    """Refuse ``--resume`` without a model to continue, or with ``-optimize`` (the zip itself is checked by ``-i``)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-i", "--trained-agent", default="")
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    args, _ = parser.parse_known_args(argv)
    if not args.trained_agent:
        raise ValueError("Invalid --resume without -i/--trained-agent: expected -i MODEL.zip, the saved model to continue")
    if args.optimize_hyperparameters:
        raise ValueError("Invalid --resume with -optimize: expected one of them (a search has no run to continue)")


@contextmanager
def safe_training(prog: str, argv: list[str]) -> Iterator[list[str]]:
    """
    Around the zoo's ``train()``: every callback closed on Ctrl-C or an error, atomic saves, and our ``--resume``
    (see the module docstring). A bad use of ``--resume`` raises ``ValueError`` (one line from the launcher).

    :param prog: program name of ``--help``
    :param argv: the ``sb3-course train`` arguments
    :return: (as the ``with`` target) the arguments for the zoo, without ``--resume``
    """
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common import off_policy_algorithm
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_course.common import safe_files
    from sb3_course.common.safe_load import UnsafeFileError

    resume, trust = "--resume" in argv, TRUST_PICKLE in argv
    zoo_argv = [arg for arg in argv if arg not in ("--resume", TRUST_PICKLE)]
    if resume:
        _check_resume(zoo_argv)
    with ExitStack() as stack:
        if not trust:
            # what -i continues: its zip, and the replay_buffer.pkl (load_replay_buffer) and vecnormalize.pkl beside it
            stack.enter_context(patched(VecNormalize, "load", staticmethod(safe_files.load_vec_normalize)))
            stack.enter_context(patched(off_policy_algorithm, "load_from_pkl", safe_files.load_replay_buffer_pkl))
            safe_pretrained = _safe_pretrained_load(ExperimentManager._load_pretrained_agent)
            stack.enter_context(patched(ExperimentManager, "_load_pretrained_agent", safe_pretrained))
        for owner, name, suffix in (
            (BaseAlgorithm, "save", "zip"),
            (OffPolicyAlgorithm, "save_replay_buffer", "pkl"),
            (VecNormalize, "save", None),
        ):
            stack.enter_context(patched(owner, name, _atomic(vars(owner)[name], suffix)))
        stack.enter_context(patched(ExperimentManager, "learn", _learn_closing_callbacks(ExperimentManager.learn, resume)))
        if resume:
            stack.enter_context(patched(ExperimentManager, "__init__", _in_model_folder(ExperimentManager.__init__)))
            resuming_load = _resuming_load(ExperimentManager._load_pretrained_agent)
            stack.enter_context(patched(ExperimentManager, "_load_pretrained_agent", resuming_load))
            stack.enter_context(patched(Monitor, "__init__", _appending_monitor(Monitor.__init__)))
        try:
            yield zoo_argv
        except UnsafeFileError as error:
            raise UnsafeFileError(
                f"{error} ({TRUST_PICKLE} to load it with the zoo's loads, running what it holds)"
            ) from error
        except SystemExit:
            if "-h" in argv or "--help" in argv:  # after the zoo's help, ours
                print(RESUME_HELP.format(prog=prog))
            raise
