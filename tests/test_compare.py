"""
Tests of ``sb3-course compare``: the statistics against values worked out by hand on small arrays, the summary and the
``--check`` on synthetic runs, then the command end to end on a tiny budget (CartPole-v1, reinforce and a2c, 2 seeds)
with the local executor and with a real local Ray runtime, resuming after a run that left no result, ``--from-logs``,
a failed run, and the one-line message when Ray is missing.
"""

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sb3_course.compare import random_scores as random_scores_module
from sb3_course.compare import stats
from sb3_course.compare.cli import main
from sb3_course.compare.report import check, write_report
from sb3_course.compare.runs import RunSpec, run_training
from sb3_course.compare.summary import summarize
from sb3_course.zoo import register_with_zoo

PROG = "sb3-course compare"
TINY = ["--envs", "CartPole-v1", "--algos", "reinforce", "a2c", "--seeds", "2", "-n", "1000"]
TINY += ["--eval-freq", "500", "--eval-episodes", "2", "--jobs", "2", "--bootstrap-reps", "200"]


# ----- the statistics, by hand -----


def test_iqm_by_hand() -> None:
    # the middle 50% of 1..8 is 3, 4, 5, 6
    summary = stats.iqm_with_ci(np.arange(1.0, 9.0), reps=100)
    assert summary["iqm"] == pytest.approx(4.5)
    assert summary["median"] == pytest.approx(4.5) and summary["mean"] == pytest.approx(4.5)
    # an outlier moves the mean, not the IQM: the middle four of 0, 0, 1, 1, 1, 1, 100, 100 are all 1
    summary = stats.iqm_with_ci(np.array([0.0, 0, 1, 1, 1, 1, 100, 100]), reps=100)
    assert summary["iqm"] == pytest.approx(1.0)
    assert summary["mean"] == pytest.approx(25.5) and summary["median"] == pytest.approx(1.0)
    # runs x tasks: the IQM of all 8 scores (2, 7, 10, 11 in the middle); median and mean of the task means 2.5, 11.5
    summary = stats.iqm_with_ci(np.array([[0.0, 10], [1, 11], [2, 12], [7, 13]]), reps=100)
    assert summary["iqm"] == pytest.approx(7.5)
    assert summary["median"] == pytest.approx(7.0) and summary["mean"] == pytest.approx(7.0)
    assert summary["n_runs"] == 4


def test_confidence_interval() -> None:
    scores = np.random.default_rng(0).normal(size=10)
    summary = stats.iqm_with_ci(scores, seed=3)
    low, high = summary["ci"]
    assert low <= summary["iqm"] <= high and low < high
    # every resample's IQM lies within the data's range
    assert scores.min() <= low and high <= scores.max()
    # a fixed seed gives the same interval, and leaves numpy's global generator as it was
    state = np.random.get_state()
    assert stats.iqm_with_ci(scores, seed=3)["ci"] == summary["ci"]
    draw = np.random.random()
    np.random.set_state(state)
    assert draw == np.random.random()
    # a degenerate sample: zero width
    assert stats.iqm_with_ci(np.full(5, 7.0))["ci"] == [7.0, 7.0]
    # two runs 0 and 10 (the IQM of two is their mean): resamples give 0 (1/4), 5 (1/2) or 10 (1/4), so the 2.5% and
    # 97.5% percentiles are 0 and 10
    assert stats.iqm_with_ci(np.array([0.0, 10.0]))["ci"] == [0.0, 10.0]


def test_probability_of_improvement_by_hand() -> None:
    def p_of(x: list[Any], y: list[Any]) -> float:
        return stats.probability_of_improvement(np.array(x, dtype=float), np.array(y, dtype=float), reps=100)["p"]

    # every run of X beats every run of Y, in every resample too
    result = stats.probability_of_improvement(np.array([1.0, 2, 3]), np.zeros(3), reps=100)
    assert result["p"] == pytest.approx(1.0) and result["ci"] == [1.0, 1.0]
    # pairs (1, 1): a tie, 1/2; (1, 3): 0; (2, 1): 1; (2, 3): 0 -> 1.5 / 4
    assert p_of([1, 2], [1, 3]) == pytest.approx(0.375)
    assert p_of([1, 3], [1, 2]) == pytest.approx(0.625)
    assert p_of([4, 5], [4, 5]) == pytest.approx(0.5)
    # averaged over tasks: X wins the first task surely, loses the second surely
    assert p_of([[1, 0], [2, 0]], [[0, 1], [0, 2]]) == pytest.approx(0.5)


def test_normalize_by_hand() -> None:
    assert stats.normalize(np.array([25.0, 475, 250]), random_score=25.0, threshold=475.0) == pytest.approx([0, 1, 0.5])
    # negative returns (Acrobot: random -500, threshold -100)
    assert stats.normalize(-300.0, random_score=-500.0, threshold=-100.0) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="threshold equals"):
        stats.normalize(1.0, random_score=2.0, threshold=2.0)


def test_steps_to_threshold_and_stability_by_hand() -> None:
    timesteps, means = [500, 1000, 1500, 2000], [100.0, 480, 470, 500]
    assert stats.steps_to_threshold(timesteps, means, 475) == 1000
    assert stats.steps_to_threshold(timesteps, means, 500) == 2000  # reaching it counts
    assert stats.steps_to_threshold(timesteps, means, 501) is None
    assert not stats.is_stable(means, 475)  # 470 is among the last three
    assert stats.is_stable(means, 470)
    assert stats.is_stable([480.0], 475)  # fewer than three evaluations: all of them
    assert not stats.is_stable([], 475)
    # median and IQM over the runs that got there: 1000, 2000, 3000, 6000, 9000, 10000 (the middle four average 5000)
    summary = stats.steps_summary([1000, None, 2000, 3000, 6000, 9000, 10000, None])
    assert summary == {"reached": 6, "n_runs": 8, "median": 4500.0, "iqm": 5000.0}
    assert stats.steps_summary([None, None]) == {"reached": 0, "n_runs": 2, "median": None, "iqm": None}


def test_performance_profile_by_hand() -> None:
    scores = {"a": np.array([[0.0], [0.5], [1.0], [1.5]])}
    profiles, intervals = stats.performance_profile(scores, np.array([0.25, 0.75, 1.25, 2.0]))
    assert profiles["a"] == pytest.approx([0.75, 0.5, 0.25, 0.0])
    assert intervals["a"][:, -1] == pytest.approx([0.0, 0.0])  # no resample has a score above 2


def test_random_scores(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shipped = random_scores_module.shipped_random_scores()
    assert set(shipped) == set(random_scores_module.SHIPPED_ENVS)
    # the shipped numbers are what the seeded measurement gives
    assert random_scores_module.measure_random_score("CartPole-v1") == shipped["CartPole-v1"]
    # another env: measured once, kept in OUT/random_scores.json, then read from there
    scores = random_scores_module.random_scores(["CartPole-v1", "FrozenLake8x8-v1"], out=tmp_path)
    assert scores["CartPole-v1"] == shipped["CartPole-v1"] and scores["FrozenLake8x8-v1"]["n_episodes"] == 100
    assert json.loads((tmp_path / "random_scores.json").read_text()) == {"FrozenLake8x8-v1": scores["FrozenLake8x8-v1"]}
    monkeypatch.setattr(random_scores_module, "measure_random_score", None)  # not called again
    again = random_scores_module.random_scores(["FrozenLake8x8-v1"], out=tmp_path)
    assert again == {"FrozenLake8x8-v1": scores["FrozenLake8x8-v1"]}


# ----- the summary and the check, on synthetic runs -----


def _fake_run(algo: str, seed: int, means: list[float]) -> dict[str, Any]:
    timesteps = [1000 * (i + 1) for i in range(len(means))]
    results = [[m - 1.0, m + 1.0] for m in means]  # two episodes per evaluation, of mean m
    return {"algo": algo, "env": "CartPole-v1", "seed": seed, "wall_s": 10.0, "fps": 100.0,
            "evaluations": {"timesteps": timesteps, "results": results, "ep_lengths": results}}  # fmt: skip


def _fake_summary() -> dict[str, Any]:
    results = [_fake_run("good", seed, [100.0, 480, 490, 475]) for seed in range(4)]
    results += [_fake_run("bad", seed, [25.0, 30, 20, 25 + seed]) for seed in range(4)]
    return summarize(results, {"CartPole-v1": 475.0}, {"CartPole-v1": {"mean": 25.0}}, reps=200)


def test_summarize() -> None:
    summary = _fake_summary()
    good, bad = (summary["envs"]["CartPole-v1"]["algos"][algo] for algo in ("good", "bad"))
    assert good["final_return"]["iqm"] == pytest.approx(475.0) and good["final_return"]["ci"] == [475.0, 475.0]
    # final returns 25, 26, 27, 28: the middle two
    assert bad["final_return"]["iqm"] == pytest.approx(26.5)
    assert good["steps_to_threshold"] == {"reached": 4, "n_runs": 4, "median": 2000.0, "iqm": 2000.0}
    assert good["stable"] == {"n": 4, "n_runs": 4, "fraction": 1.0}
    assert bad["steps_to_threshold"]["reached"] == 0 and bad["stable"]["n"] == 0
    assert good["curve"]["iqm"] == pytest.approx([100.0, 480, 490, 475]) and good["curve"]["timesteps"] == [
        1000,
        2000,
        3000,
        4000,
    ]
    (pair,) = summary["envs"]["CartPole-v1"]["probability_of_improvement"]
    assert (pair["x"], pair["y"], pair["p"]) == ("good", "bad", 1.0)
    # normalised: good at the threshold (1), bad at (26.5 - 25) / 450
    aggregate = summary["aggregate"]
    assert aggregate["algos"]["good"]["iqm"] == pytest.approx(1.0)
    assert aggregate["algos"]["bad"]["iqm"] == pytest.approx(1.5 / 450)
    assert aggregate["algos"]["good"]["seeds"] == [0, 1, 2, 3]
    assert aggregate["profile"]["algos"]["good"]["fraction"][0] == 1.0


def test_check_and_report(tmp_path: Path) -> None:
    summary = _fake_summary()
    data: dict[str, Any] = {
        "command": "sb3-course compare ...",
        "date": "today",
        "machine": "here",
        "versions": {"numpy": "2"},
        "settings": {"n_timesteps": 4000, "eval_freq": 1000, "eval_episodes": 2, "extra_args": [], "bootstrap_reps": 200,
                     "bootstrap_seed": 0},
        "thresholds": {"CartPole-v1": {"value": 475.0, "source": "the env spec's reward_threshold"}},
        "summary": summary,
        "runs": [],
        "failed": [],
    }  # fmt: skip
    same = check(data, data, "same.json")
    assert not any(row["dropped"] for row in same["rows"]) and same["settings_differ"] == []
    reference = json.loads(json.dumps(data))
    reference["summary"]["envs"]["CartPole-v1"]["algos"]["bad"]["final_return"]["ci"] = [100.0, 200.0]
    reference["settings"]["eval_episodes"] = 10
    data["check"] = check(data, reference, "ref.json")
    assert [(row["algo"], row["dropped"]) for row in data["check"]["rows"]] == [("good", False), ("bad", True)]
    assert data["check"]["settings_differ"] == ["eval_episodes: 2 here, 10 in the reference"]
    write_report(tmp_path, data)
    text = (tmp_path / "compare.md").read_text()
    assert "| good | 4 | 475.0 [475.0, 475.0] |" in text
    assert "| CartPole-v1 | bad | 26.5 | 26.5 [100.0, 200.0] | **dropped** |" in text
    assert "Not the reference's settings, eval_episodes: 2 here, 10 in the reference." in text
    for name in ("compare.json", "curves.png", "profile.png"):
        assert (tmp_path / name).stat().st_size > 0


# ----- the command -----


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    return {**env, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _compare(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``python -m sb3_course compare ARGS`` (the real launcher)."""
    command = [sys.executable, "-m", "sb3_course", "compare", *args]
    return subprocess.run(command, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=300, check=False)


def _final_returns(out: Path) -> dict[tuple[str, int], float]:
    data = json.loads((out / "compare.json").read_text())
    return {
        (algo, s["seed"]): s["final_return"]
        for algo, block in data["summary"]["envs"]["CartPole-v1"]["algos"].items()
        for s in block["per_seed"]
    }


def _results(out: Path) -> dict[Path, tuple[int, str]]:
    return {path: (path.stat().st_mtime_ns, path.read_text()) for path in sorted(out.glob("runs/*/*/*/result.json"))}


def test_compare_local_resume_from_logs_check(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    proc = _compare(*TINY, "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("compare.md", "compare.json", "curves.png", "profile.png"):
        assert (out / name).is_file()
    data = json.loads((out / "compare.json").read_text())
    assert len(data["runs"]) == 4 and data["failed"] == []
    block = data["summary"]["envs"]["CartPole-v1"]
    assert block["threshold"] == 475.0 and set(block["algos"]) == {"reinforce", "a2c"}
    for run in data["runs"]:
        # one log folder per run, the zoo's files in it
        assert (out / "runs" / run["algo"] / "CartPole-v1" / f"seed_{run['seed']}" / run["algo"] / "CartPole-v1_1").is_dir()
        assert run["evaluations"]["timesteps"][-1] <= 1000 and len(run["evaluations"]["results"][0]) == 2
        assert run["monitor"]["returns"] and run["returncode"] == 0 and run["fps"] > 0
    assert "| reinforce | 2 |" in (out / "compare.md").read_text()

    # resume: a run that left no result.json (crashed or killed) is reported and rerun, the other three are reused
    before = _results(out)
    killed = out / "runs" / "a2c" / "CartPole-v1" / "seed_1" / "result.json"
    killed_result = json.loads(killed.read_text())
    killed.unlink()
    register_with_zoo()  # what the launcher does before calling compare
    main(PROG, [*TINY, "--out", str(out)])
    assert "seed_1: no result (crashed or killed), rerunning" in capsys.readouterr().err
    after = _results(out)
    assert set(after) == set(before)
    assert [path for path in after if after[path] != before.get(path)] == [killed]
    # seeded: the rerun gives the same evaluations
    assert json.loads(killed.read_text())["evaluations"] == killed_result["evaluations"]

    # --from-logs: the same numbers from the zoo's folders, seeds read from the zoo's args.yml
    from_logs = tmp_path / "from_logs"
    main(PROG, ["--from-logs", str(out / "runs"), "--out", str(from_logs), "--check", str(out / "compare.json")])
    assert _final_returns(from_logs) == _final_returns(out)
    assert "| CartPole-v1 | a2c |" in capsys.readouterr().out

    # --check: fails, with the table, when an IQM falls below the reference's CI
    reference = json.loads((out / "compare.json").read_text())
    reference["summary"]["envs"]["CartPole-v1"]["algos"]["a2c"]["final_return"]["ci"] = [1e6, 2e6]
    (tmp_path / "reference.json").write_text(json.dumps(reference))
    with pytest.raises(SystemExit, match="below the reference's 95% CI: a2c on CartPole-v1"):
        main(PROG, ["--from-logs", str(out / "runs"), "--out", str(from_logs), "--check", str(tmp_path / "reference.json")])
    assert "**dropped**" in capsys.readouterr().out
    assert "**dropped**" in (from_logs / "compare.md").read_text()


def test_compare_ray(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the `ray` extra is not installed")
    out = tmp_path / "out"
    proc = _compare(*TINY, "--executor", "ray", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "compare.json").read_text())
    assert len(data["runs"]) == 4 and data["failed"] == []
    for run in data["runs"]:
        folder = out / "runs" / run["algo"] / "CartPole-v1" / f"seed_{run['seed']}"
        # the run trained in a temporary folder of the worker: only its result and its log's tail came back
        assert sorted(path.name for path in folder.iterdir()) == ["result.json", "train.log"]
    # the same function as the local executor: the same evaluations
    spec = RunSpec("reinforce", "CartPole-v1", 0, 1000, 500, 2)
    local = run_training(spec, tmp_path / "local")
    (ray_run,) = (run for run in data["runs"] if run["algo"] == "reinforce" and run["seed"] == 0)
    assert ray_run["evaluations"] == local["evaluations"]


def test_failed_run(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # the tabular Q-learning cannot take CartPole's Box observations: the run fails, compare writes what it has
    register_with_zoo()
    out = tmp_path / "out"
    args = ["--envs", "CartPole-v1", "--algos", "qlearning", "--seed-list", "3", "-n", "500", "--eval-freq", "250"]
    with pytest.raises(SystemExit, match="1 of 1 runs failed"):
        main(PROG, [*args, "--out", str(out)])
    assert "FAILED qlearning on CartPole-v1, seed 3" in capsys.readouterr().err
    data = json.loads((out / "compare.json").read_text())
    (failure,) = data["failed"]
    assert failure["returncode"] != 0 and failure["log_tail"]
    assert "## Failed runs" in (out / "compare.md").read_text()
    assert not (out / "runs" / "qlearning" / "CartPole-v1" / "seed_3" / "result.json").exists()


def test_ray_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(SystemExit) as error:
        main(PROG, ["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--executor", "ray", "--out", str(tmp_path)])
    message = str(error.value)
    assert 'pip install "sb3-course[ray]"' in message and "\n" not in message
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--envs", "Pendulum-v1", "--algos", "a2c", "--seeds", "1"], "Pendulum-v1 has no reward_threshold in its spec"),
        (["--envs", "CartPole-v1", "--algos", "nope", "--seeds", "1"], "unknown --algos nope"),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--seed", "3"], "compare sets --seed itself"),
        (["--envs", "CartPole-v1", "--algos", "a2c"], "--seeds (or --seed-list)"),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--threshold", "x=y"], "expected a number T or ENV=T"),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--ray-address", "auto"], "needs --executor ray"),
        (["--from-logs", "logs", "-params", "n_envs:1"], "takes no sb3-course train arguments: -params n_envs:1"),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--check", "missing.json"], "missing.json: no such"),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "0"], "--seeds must be >= 1 (got 0)"),
    ],
)
def test_usage_errors(args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(PROG, [*args, "--out", str(tmp_path)])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_step_progress(tmp_path: Path) -> None:
    """The steps bar sums the finished episodes' lengths of the runs' monitor files, and a finished run's budget."""
    from sb3_course.compare.progress import StepProgress, steps_done

    specs = [RunSpec("reinforce", "CartPole-v1", seed, 100, 50, 1) for seed in (0, 1)]
    folders = [spec.folder(tmp_path) for spec in specs]
    monitor = folders[0] / "reinforce" / "CartPole-v1_1" / "0.monitor.csv"
    monitor.parent.mkdir(parents=True)
    # a row being written (no newline yet) is not counted
    monitor.write_text('#{"t_start": 0}\nr,l,t\n12.0,12,0.1\n-3.5,30,0.2\n9.0,9')
    assert steps_done(folders[0]) == 42
    assert steps_done(folders[1]) == 0  # not started: no folder
    with StepProgress(list(zip(specs, folders, strict=True))) as progress:
        assert progress.bar.total == 200
        progress.finished(specs[1], {"n_timesteps": 100})
        assert progress.bar.n == 142
        progress.finished(specs[0], {"error": "crashed"})  # counted with the steps it trained
        assert progress.bar.n == 142
