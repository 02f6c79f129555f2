"""
The zoo's ``all_plots`` and ``plot_from_file`` (rl_zoo3.plots), run unchanged on inputs of the shapes they expect.

The zoo takes each run's last score as ``np.array(last_evals).squeeze().mean(axis=-1)`` over an array of shape
``(n_runs, n_episodes)``: the squeeze drops an axis of size 1, so with one evaluation episode it averages the runs
together (one run: it fails, ``axis -1 is out of bounds``), and with one run it stores a scalar, which
``plot_from_file`` skips before taking the ``min()`` of nothing. Here ``all_plots`` reads an evaluation of one
episode as that episode twice (the same means and standard deviations over episodes) and writes one score per run;
``plot_from_file`` reads a scalar score of a file the zoo wrote as the one score per run it stands for.
"""

import os
import pickle
from pathlib import Path
from typing import IO, Any

import numpy as np

from sb3_course.launcher.zoo import patched

_RESULTS_TABLE = "results_table"  # the key of the table in the zoo's post-processed results


def _is_post_processed(obj: Any) -> bool:
    """:return: whether ``obj`` is what the zoo's ``all_plots`` pickles: ``{env: {label: entry}, "results_table": ...}``"""
    return isinstance(obj, dict) and _RESULTS_TABLE in obj


def one_score_per_run(results: dict[str, Any]) -> dict[str, Any]:
    """
    :param results: the zoo's post-processed results (``all_plots -o``), changed in place
    :return: ``results``, each ``last_evals`` an array of one score per run: the mean over the episodes of its last
        evaluation, i.e. the last row of ``mean_per_eval`` (``(n_eval, n_runs)``) where the zoo squeezed it to a scalar
    """
    for env, entries in results.items():
        if env == _RESULTS_TABLE:
            continue
        for entry in entries.values():
            if np.ndim(entry["last_evals"]) == 0:
                # (files of older zoos have no mean_per_eval: their scalar is then one run's score)
                per_run = entry.get("mean_per_eval", np.atleast_2d(entry["last_evals"]))
                entry["last_evals"] = np.asarray(per_run)[-1]
    return results


def _at_least_two_episodes(values: np.ndarray) -> np.ndarray:
    """:return: an ``(n_eval, 1)`` array as ``(n_eval, 2)``, the episode twice; any other array unchanged"""
    if values.ndim == 2 and values.shape[1] == 1:
        return np.repeat(values, 2, axis=1)
    return values


def all_plots() -> None:
    """``rl_zoo3.plots.all_plots`` (arguments from ``sys.argv``), right with one run and with one evaluation episode."""
    from rl_zoo3.plots import all_plots as zoo_all_plots

    load, dump = np.load, pickle.dump

    def load_evaluations(file: Any, *args: Any, **kwargs: Any) -> Any:
        loaded = load(file, *args, **kwargs)
        if not isinstance(file, str | os.PathLike) or Path(file).name != "evaluations.npz":
            return loaded
        with loaded:
            return {key: _at_least_two_episodes(loaded[key]) for key in loaded.files}

    def dump_one_score_per_run(obj: Any, file: IO[bytes], *args: Any, **kwargs: Any) -> None:
        dump(one_score_per_run(obj) if _is_post_processed(obj) else obj, file, *args, **kwargs)

    with patched(np, "load", load_evaluations), patched(pickle, "dump", dump_one_score_per_run):
        zoo_all_plots()


def plot_from_file(trust_pickle: bool = False) -> None:
    """
    ``rl_zoo3.plots.plot_from_file`` (arguments from ``sys.argv``), which also plots a single run (one seed), its
    ``-i`` / ``--merge`` files read without un-pickling code unless ``trust_pickle``
    (:func:`~sb3_course.common.safe_files.load_results_pickle`).

    :param trust_pickle: un-pickle the files as the zoo does
    """
    from rl_zoo3.plots import plot_from_file as zoo_plot_from_file

    from sb3_course.common.safe_files import load_results_pickle

    load = pickle.load

    def load_one_score_per_run(file: IO[bytes], *args: Any, **kwargs: Any) -> Any:
        if trust_pickle:
            obj = load(file, *args, **kwargs)
        else:
            obj = load_results_pickle(file, getattr(file, "name", "the results file"), "--trust-pickle to un-pickle it")
        return one_score_per_run(obj) if _is_post_processed(obj) else obj

    with patched(pickle, "load", load_one_score_per_run):
        zoo_plot_from_file()
