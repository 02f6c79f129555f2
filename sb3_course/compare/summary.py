"""
From the runs' results to every number of a comparison (the content of ``compare.json``): per (env, algo) the final
return's IQM with its CI, median and mean, the steps to the threshold, the seeds that end stable, wall-clock and fps,
the evaluation curve; per env and across envs (normalised scores) the probability of improvement of each pair of
algorithms; across envs the IQM and the performance profile.

Whatever the runs hold: an evaluation with a non-finite return (NaN, inf) or no episode has no mean return (NaN),
a seed whose last evaluation has none has no final return (None) and is left out of the statistics of final returns
(each says over how many runs it is), and the curve is drawn on the evaluation timesteps that all seeds share. Every
number of the summary is finite or None.
"""

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_course.compare import stats


def _unique(values: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(values))


def eval_means(result: dict[str, Any]) -> np.ndarray:
    """
    :return: the mean return of each evaluation of a run, NaN for an evaluation with no episode or a return that is
        not finite (None in a result read back from JSON)
    """
    means = []
    for returns in result["evaluations"]["results"]:
        returns = np.asarray(returns, dtype=float).ravel()
        mean = returns.mean() if returns.size and np.isfinite(returns).all() else np.nan
        means.append(mean if np.isfinite(mean) else np.nan)
    return np.array(means, dtype=float)


def _finite(value: Any) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def training_episodes(result: dict[str, Any]) -> int | None:
    """:return: how many training episodes the run finished, None when it has no monitor files"""
    if "training_episodes" in result:
        return result["training_episodes"]
    # a result written before the count was kept
    monitor = result.get("monitor")
    return None if monitor is None else len(monitor["returns"])


def _per_seed(result: dict[str, Any], threshold: float, random_score: float) -> dict[str, Any]:
    timesteps, means = result["evaluations"]["timesteps"], eval_means(result)
    final = _finite(means[-1]) if len(means) else None
    return {
        "seed": result["seed"],
        "final_return": final,
        "normalized_final_return": None if final is None else _finite(stats.normalize(final, random_score, threshold)),
        "steps_to_threshold": stats.steps_to_threshold(timesteps, means, threshold),
        "stable": stats.is_stable(means, threshold),
        "evaluations": len(timesteps),
        "training_episodes": training_episodes(result),
        "wall_s": _finite(result.get("wall_s")),
        "fps": _finite(result.get("fps")),
    }


def _mean_of(values: list[Any]) -> float | None:
    known = [v for v in values if v is not None]
    return _finite(np.mean(known)) if known else None


def _curve(runs: list[dict[str, Any]], reps: int, seed: int) -> dict[str, Any]:
    """
    The IQM over seeds of the mean return at each evaluation timestep that every seed has (seeds that stopped early,
    or evaluated on another grid, share fewer), None where a seed has no mean return.
    """
    grids = [dict(zip(r["evaluations"]["timesteps"], eval_means(r), strict=True)) for r in runs]
    common = sorted(set.intersection(*(set(grid) for grid in grids)))
    curves = np.array([[grid[t] for t in common] for grid in grids], dtype=float).reshape(len(runs), len(common))
    known = np.flatnonzero(np.isfinite(curves).all(axis=0))
    iqm: list[float | None] = [None] * len(common)
    ci: list[list[float | None]] = [[None] * len(common), [None] * len(common)]
    if len(known) > 0:
        point, interval = stats.iqm_curve(curves[:, None, known], reps=reps, seed=seed)
        for i, column in enumerate(known):
            iqm[column], ci[0][column], ci[1][column] = (_finite(v) for v in (point[i], *interval[:, i]))
    return {
        "timesteps": [int(t) for t in common],
        "iqm": iqm,
        "ci": ci,
        "n_seeds": len(runs),
        # the evaluations of single seeds that the curve leaves out
        "evaluations_left_out": sum(len(r["evaluations"]["timesteps"]) for r in runs) - len(runs) * len(common),
    }


def summarize_algo(runs: list[dict[str, Any]], threshold: float, random_score: float, reps: int, seed: int) -> dict[str, Any]:
    """
    :param runs: the successful runs of one (env, algo), one per seed
    :param threshold: the env's threshold
    :param random_score: the random policy's mean return on the env
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the numbers of one (env, algo) (see the module's docstring), ``per_seed`` too, and the seeds that
        finished no training episode (``no_training_episode``) and that have no final return (``no_final_return``)
    """
    per_seed = [_per_seed(r, threshold, random_score) for r in runs]
    stable = [s["stable"] for s in per_seed]
    return {
        "seeds": [s["seed"] for s in per_seed],
        "no_training_episode": [s["seed"] for s in per_seed if s["training_episodes"] == 0],
        "no_final_return": [s["seed"] for s in per_seed if s["final_return"] is None],
        "final_return": stats.iqm_with_ci(np.array([s["final_return"] for s in per_seed], dtype=float), reps=reps, seed=seed),
        "normalized_final_return": stats.iqm_with_ci(
            np.array([s["normalized_final_return"] for s in per_seed], dtype=float), reps=reps, seed=seed
        ),
        "steps_to_threshold": stats.steps_summary([s["steps_to_threshold"] for s in per_seed]),
        "stable": {"n": int(sum(stable)), "n_runs": len(stable), "fraction": float(np.mean(stable))},
        "wall_s": _mean_of([s["wall_s"] for s in per_seed]),
        "fps": _mean_of([s["fps"] for s in per_seed]),
        "curve": _curve(runs, reps, seed),
        "per_seed": per_seed,
    }


def _pairs(scores: dict[str, np.ndarray], reps: int, seed: int) -> list[dict[str, Any]]:
    """P(X > Y) of each pair, X before Y in the order of the algorithms (P(Y > X) = 1 - P(X > Y))."""
    return [
        {"x": x, "y": y, **stats.probability_of_improvement(scores[x], scores[y], reps=reps, seed=seed)}
        for x, y in itertools.combinations(scores, 2)
    ]


def _aggregate(envs: dict[str, dict[str, Any]], algos: list[str], reps: int, seed: int) -> dict[str, Any]:
    """Across envs, on normalised final returns: per algorithm the seeds with a final return on every env, runs x envs."""
    scores: dict[str, np.ndarray] = {}
    seeds_used: dict[str, list[int]] = {}
    for algo in algos:
        blocks = [env["algos"].get(algo) for env in envs.values()]
        if any(block is None for block in blocks):
            continue
        by_env = [
            {s["seed"]: s["normalized_final_return"] for s in block["per_seed"] if s["normalized_final_return"] is not None}
            for block in blocks
        ]
        seeds = sorted(set.intersection(*(set(by_seed) for by_seed in by_env)))
        if not seeds:
            continue
        scores[algo] = np.array([[by_seed[s] for s in seeds] for by_seed in by_env], dtype=float).T
        seeds_used[algo] = seeds
    if not scores:
        return {"envs": list(envs), "algos": {}, "probability_of_improvement": [], "profile": None}
    all_scores = np.concatenate([s.ravel() for s in scores.values()])
    taus = np.linspace(min(0.0, all_scores.min()), max(1.25, all_scores.max()), 101)
    profiles, intervals = stats.performance_profile(scores, taus, reps=reps, seed=seed)
    return {
        "envs": list(envs),
        "algos": {
            algo: {"seeds": seeds_used[algo], **stats.iqm_with_ci(matrix, reps=reps, seed=seed)}
            for algo, matrix in scores.items()
        },
        "probability_of_improvement": _pairs(scores, reps, seed),
        "profile": {
            "taus": taus.tolist(),
            "algos": {algo: {"fraction": profiles[algo].tolist(), "ci": intervals[algo].tolist()} for algo in scores},
        },
    }


def summarize(
    results: list[dict[str, Any]],
    thresholds: dict[str, float],
    random_scores: dict[str, dict[str, Any]],
    reps: int = stats.REPS,
    seed: int = stats.SEED,
) -> dict[str, Any]:
    """
    :param results: the successful runs' results
    :param thresholds: per env, the return that counts as solved
    :param random_scores: per env, the random policy's score (``mean``)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: ``envs`` (per env: ``threshold``, ``random_score``, per algo :func:`summarize_algo`, the
        ``probability_of_improvement`` of each pair on the final returns) and ``aggregate`` (across envs)
    """
    envs: dict[str, dict[str, Any]] = {}
    algos = _unique([r["algo"] for r in results])
    for env in _unique([r["env"] for r in results]):
        threshold, random_score = thresholds[env], random_scores[env]["mean"]
        block: dict[str, Any] = {"threshold": threshold, "random_score": random_score, "algos": {}}
        finals: dict[str, np.ndarray] = {}
        for algo in algos:
            runs = sorted((r for r in results if r["env"] == env and r["algo"] == algo), key=lambda r: r["seed"])
            if runs:
                block["algos"][algo] = summarize_algo(runs, threshold, random_score, reps, seed)
                finals[algo] = np.array([s["final_return"] for s in block["algos"][algo]["per_seed"]], dtype=float)
        block["probability_of_improvement"] = _pairs(finals, reps, seed)
        envs[env] = block
    return {"envs": envs, "aggregate": _aggregate(envs, algos, reps, seed)}
