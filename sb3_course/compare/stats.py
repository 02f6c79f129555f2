"""
The statistics of ``sb3-course compare``, after Agarwal et al. (2021), "Deep Reinforcement Learning at the Edge of the
Statistical Precipice" (https://arxiv.org/abs/2108.13264), computed with their library ``rliable``: the interquartile
mean (IQM) of the runs with a stratified bootstrap confidence interval, the probability of improvement, performance
profiles; plus the sample-efficiency numbers (steps to a threshold, stability) and the normalisation of scores
(random policy 0, threshold 1). How and why: docs/compare.md.
"""

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import scipy.stats
from rliable import library as rly
from rliable import metrics

# rliable's default confidence level; 2000 bootstrap replications, its default for performance profiles
CONFIDENCE = 0.95
REPS = 2000
SEED = 0


@contextmanager
def _seeded_numpy(seed: int) -> Iterator[None]:
    """
    Seed numpy's global generator, restored afterwards: rliable's stratified bootstrap draws its resamples with
    ``np.random.choice`` (``StratifiedBootstrap.update_indices``), not with the ``random_state`` it is given.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval_estimate(
    scores: np.ndarray | Sequence[np.ndarray],
    func: Callable[..., np.ndarray],
    reps: int = REPS,
    seed: int = SEED,
) -> tuple[np.ndarray, np.ndarray]:
    """
    A point estimate and its stratified bootstrap confidence interval (``rliable.library.get_interval_estimates``,
    percentile method): runs are resampled with replacement within each task.

    :param scores: a matrix (runs x tasks [x ...]), or a list of them for a function of several (e.g. two algorithms)
    :param func: the statistic, returning a 1D array
    :param reps: number of bootstrap replications
    :param seed: seed of the resampling
    :return: the point estimate (1D) and the interval (2 x the same shape: lower bounds, upper bounds)
    """
    with _seeded_numpy(seed):
        points, intervals = rly.get_interval_estimates({"x": scores}, func, reps=reps, confidence_interval_size=CONFIDENCE)
    return np.asarray(points["x"], dtype=float), np.asarray(intervals["x"], dtype=float)


def _iqm(scores: np.ndarray) -> np.ndarray:
    return np.array([metrics.aggregate_iqm(scores)])


def finite_runs(scores: np.ndarray | Sequence[Any]) -> np.ndarray:
    """
    :param scores: a matrix (runs x tasks), or a vector of runs on one task (None: no score)
    :return: the matrix of the runs whose scores are all finite numbers (runs x tasks)
    """
    scores = np.asarray(scores, dtype=float)
    scores = scores[:, None] if scores.ndim == 1 else scores
    return scores[np.isfinite(scores).all(axis=1)]


def iqm_with_ci(scores: np.ndarray, reps: int = REPS, seed: int = SEED) -> dict[str, Any]:
    """
    :param scores: a matrix (runs x tasks), or a vector of runs on one task; a run with a non-finite score (NaN,
        inf, None) is left out
    :param reps: bootstrap replications
    :param seed: seed of the resampling
    :return: ``iqm`` (the mean of the middle 50% of all scores: the 25% trimmed mean), ``ci`` ([lower, upper], 95%),
        ``median`` and ``mean`` (on one task: of the runs; on several: rliable's, of the tasks' mean scores),
        ``n_runs`` (the runs used); the numbers are None when no run is left
    """
    scores = finite_runs(scores)
    if len(scores) == 0 or scores.shape[1] == 0:
        return {"iqm": None, "ci": [None, None], "median": None, "mean": None, "n_runs": 0}
    point, interval = interval_estimate(scores, _iqm, reps=reps, seed=seed)
    one_task = scores.shape[1] == 1
    return {
        "iqm": float(point[0]),
        "ci": [float(interval[0, 0]), float(interval[1, 0])],
        "median": float(np.median(scores) if one_task else metrics.aggregate_median(scores)),
        "mean": float(metrics.aggregate_mean(scores)),
        "n_runs": int(scores.shape[0]),
    }


def _probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> np.ndarray:
    return np.array([metrics.probability_of_improvement(scores_x, scores_y)])


def probability_of_improvement(
    scores_x: np.ndarray, scores_y: np.ndarray, reps: int = REPS, seed: int = SEED
) -> dict[str, Any]:
    """
    P(X > Y): the probability that a run of X scores higher than a run of Y on the same task (ties count half; the
    Mann-Whitney U statistic over the number of pairs), averaged over tasks, with its bootstrap CI (the runs of X and
    of Y resampled independently).

    :param scores_x: runs x tasks (or a vector of runs on one task); a run with a non-finite score is left out
    :param scores_y: runs x tasks (or a vector), the same tasks
    :param reps: bootstrap replications
    :param seed: seed of the resampling
    :return: ``p`` and ``ci`` ([lower, upper]), None when X or Y has no run left
    """
    scores_x, scores_y = finite_runs(scores_x), finite_runs(scores_y)
    if len(scores_x) == 0 or len(scores_y) == 0:
        return {"p": None, "ci": [None, None]}
    point, interval = interval_estimate([scores_x, scores_y], _probability_of_improvement, reps=reps, seed=seed)
    return {"p": float(point[0]), "ci": [float(interval[0, 0]), float(interval[1, 0])]}


def iqm_curve(curves: np.ndarray, reps: int = REPS, seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """
    The IQM over runs at each evaluation, with its pointwise bootstrap CI (rliable's sample-efficiency curves).

    :param curves: runs x tasks x evaluations
    :param reps: bootstrap replications
    :param seed: seed of the resampling
    :return: the IQM (evaluations,) and the interval (2 x evaluations)
    """

    def iqm_per_evaluation(scores: np.ndarray) -> np.ndarray:
        # rliable's aggregate_iqm (the 25% trimmed mean of all runs and tasks) at each evaluation, in one call
        return scipy.stats.trim_mean(scores.reshape(-1, scores.shape[-1]), proportiontocut=0.25, axis=0)

    return interval_estimate(np.asarray(curves, dtype=float), iqm_per_evaluation, reps=reps, seed=seed)


def performance_profile(
    scores: dict[str, np.ndarray], taus: np.ndarray, reps: int = REPS, seed: int = SEED
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    Performance profiles (``rliable.library.create_performance_profile``): for each tau, the fraction of all runs
    (of all tasks) whose normalised score is above tau, with its bootstrap CI.

    :param scores: per algorithm, the normalised scores (runs x tasks)
    :param taus: the thresholds
    :param reps: bootstrap replications
    :param seed: seed of the resampling
    :return: per algorithm, the profile (len(taus),) and its interval (2 x len(taus))
    """
    with _seeded_numpy(seed):
        profiles, intervals = rly.create_performance_profile(scores, taus, reps=reps, confidence_interval_size=CONFIDENCE)
    return profiles, intervals


def normalize(scores: np.ndarray | float, random_score: float, threshold: float) -> np.ndarray:
    """
    Normalised score: 0 for the random policy, 1 at the threshold (Atari's human-normalised score, with the
    env's threshold for the human).

    :param scores: returns
    :param random_score: mean return of the uniformly random policy
    :param threshold: the return that counts as solved
    :return: ``(scores - random_score) / (threshold - random_score)``
    """
    if threshold == random_score:
        raise ValueError(f"cannot normalise: the threshold equals the random policy's return ({threshold})")
    return (np.asarray(scores, dtype=float) - random_score) / (threshold - random_score)


def steps_to_threshold(timesteps: Sequence[int], mean_returns: Sequence[float] | np.ndarray, threshold: float) -> int | None:
    """
    :param timesteps: the evaluation timesteps
    :param mean_returns: the mean return of each evaluation
    :param threshold: the return to reach
    :return: the first evaluation timestep whose mean return is finite and >= threshold, None if none is
    """
    means = np.asarray(mean_returns, dtype=float)
    reached = np.flatnonzero(np.isfinite(means) & (means >= threshold))
    return int(timesteps[reached[0]]) if len(reached) > 0 else None


def is_stable(mean_returns: Sequence[float] | np.ndarray, threshold: float, last: int = 3) -> bool:
    """
    :param mean_returns: the mean return of each evaluation
    :param threshold: the return to hold
    :param last: how many of the last evaluations must be at or above it (all of them when there are fewer)
    :return: whether the run ends stable: its last ``last`` evaluations all finite and >= threshold
    """
    tail = np.asarray(mean_returns, dtype=float)[-last:]
    return bool(len(tail) > 0 and np.all(np.isfinite(tail) & (tail >= threshold)))


def steps_summary(steps: Sequence[int | None]) -> dict[str, Any]:
    """
    :param steps: per run, the steps to threshold (None: never reached)
    :return: ``reached`` (how many runs got there), ``n_runs``, and the ``median`` and ``iqm`` over those that did
        (None when none did)
    """
    reached = np.array([s for s in steps if s is not None], dtype=float)
    summary: dict[str, Any] = {"reached": len(reached), "n_runs": len(steps), "median": None, "iqm": None}
    if len(reached) > 0:
        summary.update(median=float(np.median(reached)), iqm=float(metrics.aggregate_iqm(reached)))
    return summary
