"""
Property-based tests (Hypothesis) of ``sb3-course compare``'s readers and statistics: generated monitor files (header
only, empty, one row, rows cut short, text that is no monitor file, several envs of which some finished nothing),
generated ``evaluations.npz`` (1..n evaluations, NaN and infinite returns, various episode counts) and generated
result sets (algorithms x seeds, each seed on its own evaluation grid) fed through the readers, ``summarize`` and the
markdown report. What must hold: no crash; every number of the summary finite or None; the IQM and its interval
within the range of the finite scores; the steps to the threshold the first evaluation at or above it, None when
none is; the curve on the timesteps all seeds share.
"""

import json
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from stable_baselines3.common.monitor import load_results
from test_compare import compare_data, write_monitor, write_zoo_run

from sb3_course.compare import stats
from sb3_course.compare.readers import read_monitor
from sb3_course.compare.report import markdown, write_json
from sb3_course.compare.runs import collect_zoo_run, from_logs
from sb3_course.compare.summary import summarize

ENV, THRESHOLD, RANDOM_SCORE = "CartPole-v1", 100.0, 20.0
# bootstrap replications: enough to exercise the resampling, few enough for many examples
REPS = 10

finite_returns = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
returns = st.one_of(finite_returns, st.sampled_from([math.nan, math.inf, -math.inf]))
episode = st.tuples(returns, st.integers(min_value=1, max_value=500), st.floats(min_value=0.0, max_value=1e4))
# what a monitor file of one env holds: its episodes (none: the header only), or a file that is not complete
well_formed = st.lists(episode, max_size=4)
# (empty; the first line only; a row cut short, in its length or its time; no "#" line)
broken = st.sampled_from(
    ["", '#{"t_start": 5.0}\n', '#{"t_start": 5.0}\nr,l,t\n2.0,3', '#{"t_start": 5.0}\nr,l,t\n2.0,3,0.', "r,l,t\n1.0,2,0.5\n"]
)


def _tolerance(values: np.ndarray) -> float:
    return 1e-9 * max(1.0, float(np.abs(values).max()))


def _numbers(value: Any) -> Iterator[Any]:
    """Every leaf of nested dicts and lists."""
    if isinstance(value, dict):
        for item in value.values():
            yield from _numbers(item)
    elif isinstance(value, list | tuple):
        for item in value:
            yield from _numbers(item)
    else:
        yield value


def _assert_finite_or_none(summary: dict[str, Any]) -> None:
    for value in _numbers(summary):
        assert value is None or not isinstance(value, float) or math.isfinite(value), value
    json.dumps(summary, allow_nan=False)


# ----- the monitor files -----


@given(files=st.lists(st.one_of(well_formed, broken), min_size=1, max_size=5))
def test_read_monitor(files: list[Any]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        for rank, content in enumerate(files):
            path = Path(folder) / f"{rank}.monitor.csv"
            if isinstance(content, str):
                path.write_text(content)
            else:
                write_monitor(path, content, t_start=1000.0 + rank)
        monitor = read_monitor(Path(folder))
        assert monitor is not None
        episodes = [e for content in files if isinstance(content, list) for e in content]
        assert monitor["envs"] == len(files)
        assert monitor["envs_without_episode"] == sum(not (isinstance(content, list) and content) for content in files)
        assert len(monitor["returns"]) == len(monitor["lengths"]) == len(monitor["t"]) == len(episodes)
        assert monitor["t"] == sorted(monitor["t"]) and all(isinstance(length, int) for length in monitor["lengths"])
        assert sorted(monitor["lengths"]) == sorted(length for _, length, _ in episodes)
        if all(isinstance(content, list) for content in files) and episodes:
            # well-formed files: the episodes of SB3's load_results
            frame = load_results(folder)
            assert sorted(monitor["lengths"]) == sorted(frame["l"].tolist())
            assert sorted(monitor["t"]) == pytest.approx(sorted(frame["t"].tolist()), abs=1e-3)
            ours, sb3 = np.array(monitor["returns"]), frame["r"].to_numpy(dtype=float)
            assert np.isnan(ours).sum() == np.isnan(sb3).sum()
            assert np.sort(ours[~np.isnan(ours)]) == pytest.approx(np.sort(sb3[~np.isnan(sb3)]))


@given(files=st.lists(st.text(max_size=60), min_size=1, max_size=3))
def test_read_monitor_of_any_text(files: list[str]) -> None:
    """Files that are anything: read or counted as holding no episode, never a crash."""
    with tempfile.TemporaryDirectory() as folder:
        for rank, text in enumerate(files):
            (Path(folder) / f"{rank}.monitor.csv").write_text(text, errors="replace")
        monitor = read_monitor(Path(folder))
        assert monitor is not None and monitor["envs"] == len(files)
        assert len(monitor["returns"]) == len(monitor["lengths"]) == len(monitor["t"])
        assert 0 <= monitor["envs_without_episode"] <= len(files)
        assert all(math.isfinite(t) for t in monitor["t"]) and monitor["t"] == sorted(monitor["t"])


# ----- the evaluations of one run -----


@st.composite
def evaluations(draw: st.DrawFn, min_size: int = 1) -> tuple[list[int], list[list[float]]]:
    """An evaluation grid (increasing timesteps) and each evaluation's episode returns."""
    n_evals = draw(st.integers(min_value=min_size, max_value=6))
    n_episodes = draw(st.integers(min_value=1, max_value=4))
    freq = draw(st.sampled_from([250, 500, 1000]))
    start = draw(st.integers(min_value=1, max_value=3))
    timesteps = [freq * (start + i) for i in range(n_evals)]
    results = draw(st.lists(st.lists(returns, min_size=n_episodes, max_size=n_episodes), min_size=n_evals, max_size=n_evals))
    return timesteps, results


def _mean_or_none(episode_returns: list[float]) -> float | None:
    """The mean return of an evaluation, None when it has a return that is not finite."""
    if not np.isfinite(episode_returns).all():
        return None
    mean = float(np.mean(episode_returns))
    return mean if math.isfinite(mean) else None


@given(run=evaluations(min_size=0), monitors=st.lists(well_formed, max_size=3))
def test_collect_zoo_run(run: tuple[list[int], list[list[float]]], monitors: list[Any]) -> None:
    timesteps, results = run
    with tempfile.TemporaryDirectory() as folder:
        result = collect_zoo_run(write_zoo_run(Path(folder), timesteps, results, monitors=monitors))
    # no evaluation: a failure; else its evaluations as they were written
    assert ("error" in result) == (not timesteps)
    assert result["evaluations"]["timesteps"] == timesteps
    np.testing.assert_array_equal(np.array(result["evaluations"]["results"]).reshape(-1), np.array(results).reshape(-1))
    assert result["training_episodes"] == (sum(map(len, monitors)) if monitors else None)
    if not timesteps:
        return
    summary = summarize([result], {ENV: THRESHOLD}, {ENV: {"mean": RANDOM_SCORE}}, reps=REPS)
    _assert_finite_or_none(summary)
    (per_seed,) = summary["envs"][ENV]["algos"]["a2c"]["per_seed"]
    final = _mean_or_none(results[-1])
    assert per_seed["final_return"] == (None if final is None else pytest.approx(final))
    assert per_seed["training_episodes"] == result["training_episodes"]


# ----- the statistics -----


@given(scores=st.lists(returns, min_size=0, max_size=12))
def test_iqm_within_the_finite_scores(scores: list[float]) -> None:
    summary = stats.iqm_with_ci(np.array(scores, dtype=float), reps=REPS)
    finite = np.array([s for s in scores if math.isfinite(s)])
    assert summary["n_runs"] == len(finite)
    if len(finite) == 0:
        assert summary == {"iqm": None, "ci": [None, None], "median": None, "mean": None, "n_runs": 0}
        return
    low, high, tolerance = finite.min(), finite.max(), _tolerance(finite)
    assert low - tolerance <= summary["iqm"] <= high + tolerance
    assert low - tolerance <= summary["ci"][0] <= summary["ci"][1] + tolerance
    assert summary["ci"][1] <= high + tolerance
    assert summary["median"] == pytest.approx(np.median(finite)) and summary["mean"] == pytest.approx(finite.mean())


@given(x=st.lists(returns, max_size=6), y=st.lists(returns, max_size=6))
def test_probability_of_improvement(x: list[float], y: list[float]) -> None:
    xy = stats.probability_of_improvement(np.array(x, dtype=float), np.array(y, dtype=float), reps=REPS)
    yx = stats.probability_of_improvement(np.array(y, dtype=float), np.array(x, dtype=float), reps=REPS)
    if not any(map(math.isfinite, x)) or not any(map(math.isfinite, y)):
        assert xy == yx == {"p": None, "ci": [None, None]}
        return
    assert 0.0 <= xy["ci"][0] <= xy["ci"][1] <= 1.0 and 0.0 <= xy["p"] <= 1.0
    # ties count half: P(X > Y) + P(Y > X) = 1
    assert xy["p"] + yx["p"] == pytest.approx(1.0)


@given(means=st.lists(returns, max_size=8), threshold=finite_returns)
def test_steps_to_threshold_and_stability(means: list[float], threshold: float) -> None:
    timesteps = [100 * (i + 1) for i in range(len(means))]
    reached = [t for t, m in zip(timesteps, means, strict=True) if math.isfinite(m) and m >= threshold]
    assert stats.steps_to_threshold(timesteps, means, threshold) == (reached[0] if reached else None)
    tail = means[-3:]
    assert stats.is_stable(means, threshold) == (bool(tail) and all(math.isfinite(m) and m >= threshold for m in tail))


# ----- result sets across seeds, through from_logs, summarize and the report -----


@st.composite
def result_sets(draw: st.DrawFn) -> dict[tuple[str, int], tuple[list[int], list[list[float]], list[Any]]]:
    """Per (algo, seed): its evaluation grid and returns, and its monitor files (some envs finishing nothing)."""
    algos = draw(st.lists(st.sampled_from(["a2c", "ppo", "reinforce"]), min_size=1, max_size=2, unique=True))
    runs = {}
    for algo in algos:
        for seed in range(draw(st.integers(min_value=1, max_value=4))):
            timesteps, results = draw(evaluations())
            runs[algo, seed] = timesteps, results, draw(st.lists(well_formed, max_size=2))
    return runs


@given(runs=result_sets(), threshold=st.floats(min_value=-50.0, max_value=1e4).filter(lambda t: t != RANDOM_SCORE))
def test_summarize_and_report(runs: dict[tuple[str, int], Any], threshold: float) -> None:
    with tempfile.TemporaryDirectory() as folder:
        folders = [
            write_zoo_run(
                Path(folder) / algo / f"{ENV}_{seed + 1}", timesteps, results, seed=seed, algo=algo, monitors=monitors
            )
            for (algo, seed), (timesteps, results, monitors) in runs.items()
        ]
        results = from_logs([Path(folder)])
    assert len(folders) == len(results) and not any("error" in r for r in results)
    summary = summarize(results, {ENV: threshold}, {ENV: {"mean": RANDOM_SCORE}}, reps=REPS)
    _assert_finite_or_none(summary)
    block = summary["envs"][ENV]
    for algo, numbers in block["algos"].items():
        seeds = sorted(seed for a, seed in runs if a == algo)
        assert numbers["seeds"] == seeds
        finals = [_mean_or_none(runs[algo, seed][1][-1]) for seed in seeds]
        assert [s["final_return"] for s in numbers["per_seed"]] == [None if f is None else pytest.approx(f) for f in finals]
        assert numbers["no_final_return"] == [seed for seed, f in zip(seeds, finals, strict=True) if f is None]
        known = np.array([f for f in finals if f is not None])
        final = numbers["final_return"]
        assert final["n_runs"] == len(known)
        if len(known):
            tolerance = _tolerance(known)
            assert known.min() - tolerance <= final["iqm"] <= known.max() + tolerance
            assert known.min() - tolerance <= final["ci"][0] <= final["ci"][1] <= known.max() + tolerance
        else:
            assert final["iqm"] is None and final["ci"] == [None, None]
        for seed, per_seed in zip(seeds, numbers["per_seed"], strict=True):
            timesteps, results_, monitors = runs[algo, seed]
            means = [_mean_or_none(r) for r in results_]
            reached = [t for t, m in zip(timesteps, means, strict=True) if m is not None and m >= threshold]
            assert per_seed["steps_to_threshold"] == (reached[0] if reached else None)
            assert per_seed["training_episodes"] == (sum(map(len, monitors)) if monitors else None)
        assert numbers["steps_to_threshold"]["reached"] == sum(
            s["steps_to_threshold"] is not None for s in numbers["per_seed"]
        )
        assert numbers["no_training_episode"] == [s["seed"] for s in numbers["per_seed"] if s["training_episodes"] == 0]
        # the curve: on the timesteps every seed has; at each, within the seeds' mean returns (None if one has none)
        curve = numbers["curve"]
        grids = [dict(zip(runs[algo, seed][0], runs[algo, seed][1], strict=True)) for seed in seeds]
        assert curve["timesteps"] == sorted(set.intersection(*(set(grid) for grid in grids)))
        for i, t in enumerate(curve["timesteps"]):
            at_t = np.array([_mean_or_none(grid[t]) for grid in grids], dtype=float)
            if np.isnan(at_t).any():
                assert curve["iqm"][i] is None
            else:
                assert at_t.min() - _tolerance(at_t) <= curve["iqm"][i] <= at_t.max() + _tolerance(at_t)
    for pair in block["probability_of_improvement"]:
        assert pair["p"] is None or 0.0 <= pair["p"] <= 1.0
    data = compare_data(summary, results, [])
    text = markdown(data)
    assert f"## {ENV}" in text and all(f"| {algo} |" in text for algo in block["algos"])
    for algo, numbers in block["algos"].items():
        for seed in numbers["no_training_episode"]:
            assert f"{algo} seed {seed} finished no training episode" in text
    # compare.json: strict JSON (a NaN or infinite return is null)
    with tempfile.TemporaryDirectory() as folder:
        write_json(Path(folder) / "compare.json", data)
        json.loads((Path(folder) / "compare.json").read_text(), parse_constant=lambda name: pytest.fail(f"{name} in JSON"))
