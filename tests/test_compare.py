"""
Tests of ``sb3-course compare``: the statistics against values worked out by hand on small arrays, the summary and the
``--check`` on synthetic runs, the readers on zoo folders of odd runs (no training episode, empty monitor files, one
evaluation, NaN returns, seeds on other evaluation grids), then the command end to end on a tiny budget (CartPole-v1,
reinforce and a2c, 2 seeds) with the local executor and with a real local Ray runtime, resuming after a run that left
no result, ``--from-logs``, a failed run, a run that finished no training episode, the one-line message when Ray is
missing, the nice value of the training subprocess and the progress line.
"""

import json
import math
import os
import subprocess
import sys
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from stable_baselines3.common.monitor import ResultsWriter, load_results

from sb3_course.compare import executors as executors_module
from sb3_course.compare import random_scores as random_scores_module
from sb3_course.compare import stats
from sb3_course.compare.report import check, markdown, write_report
from sb3_course.compare.runs import RunSpec, collect_zoo_run, current_niceness, from_logs, run_subprocess, run_training
from sb3_course.compare.summary import summarize
from sb3_course.compare.training import train_all
from sb3_course.launcher.commands.compare import run as main
from sb3_course.launcher.zoo import register_with_zoo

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
    # 4 runs, 2 CPUs: the progress line says when 2 wait for one
    assert "2 training, 2 waiting for a CPU" in proc.stderr
    data = json.loads((out / "compare.json").read_text())
    assert len(data["runs"]) == 4 and data["failed"] == []
    # the trainings ran at the priority of the process that started compare, not at Ray's lower worker priority
    assert [run["niceness"] for run in data["runs"]] == [current_niceness()] * 4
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
        (
            ["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "1", "--check", "missing.json"],
            "--check missing.json: no such file, nor a shipped reference (acrobot_pg, ",
        ),
        (["--envs", "CartPole-v1", "--algos", "a2c", "--seeds", "0"], "--seeds must be >= 1 (got 0)"),
    ],
)
def test_usage_errors(args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(PROG, [*args, "--out", str(tmp_path)])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_shipped_references() -> None:
    """``--check NAME`` reads a stored reference of benchmarks/reference, shipped as package data; a path wins."""
    from sb3_course.compare.references import reference_file, shipped_references

    stored = sorted(path.stem for path in (Path(__file__).parents[1] / "benchmarks" / "reference").glob("*.json"))
    assert sorted(shipped_references()) == stored and "cartpole_pg" in stored
    for value in ("cartpole_pg", "cartpole_pg.json"):
        reference = reference_file(value)
        assert reference is not None and json.loads(reference.read_text())["summary"]["envs"]["CartPole-v1"]
    assert reference_file("nope") is None
    assert reference_file(__file__) == Path(__file__)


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


def test_compare_run_without_training_episode(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    8 envs and 64 steps: no env finishes a training episode (every monitor file holds only its header). The run is
    reported as such, with its evaluations, by the comparison and by ``--from-logs``; it is no failure.
    """
    register_with_zoo()
    out = tmp_path / "out"
    args = ["--envs", "CartPole-v1", "--algos", "a2c", "--seed-list", "0", "-n", "64", "--eval-freq", "32"]
    args += ["--eval-episodes", "2", "--bootstrap-reps", "50", "-params", "n_envs:8"]
    main(PROG, [*args, "--out", str(out)])
    for folder, source in ((out, "trained"), (tmp_path / "report", "from logs")):
        if source == "from logs":
            main(PROG, ["--from-logs", str(out / "runs"), "--out", str(folder), "--bootstrap-reps", "50"])
        data = json.loads((folder / "compare.json").read_text())
        assert data["failed"] == [], source
        (run,) = data["runs"]
        assert run["training_episodes"] == 0 and run["monitor"]["envs"] == 8 and run["monitor"]["envs_without_episode"] == 8
        (per_seed,) = data["summary"]["envs"]["CartPole-v1"]["algos"]["a2c"]["per_seed"]
        assert per_seed["training_episodes"] == 0
        assert per_seed["final_return"] == pytest.approx(np.mean(run["evaluations"]["results"][-1]))
        assert "a2c seed 0 finished no training episode" in (folder / "compare.md").read_text()


# ----- the readers, on zoo folders of odd runs -----


def write_monitor(path: Path, episodes: Sequence[tuple[float, int, float]], t_start: float = 1000.0) -> None:
    """A ``*.monitor.csv`` as SB3's ``Monitor`` writes it (its ``ResultsWriter``): episodes (return, length, time)."""
    writer = ResultsWriter(str(path), header={"t_start": t_start, "env_id": "CartPole-v1"})
    for r, length, t in episodes:
        writer.write_row({"r": r, "l": length, "t": t})
    writer.close()


def write_zoo_run(
    save_path: Path,
    timesteps: Sequence[int],
    results: Any,
    seed: int = 0,
    algo: str = "a2c",
    env: str = "CartPole-v1",
    monitors: Sequence[Sequence[tuple[float, int, float]] | str] = (),
) -> Path:
    """
    A zoo run's folder as the zoo writes it: ``ENV/args.yml`` and ``ENV/config.yml`` (yaml dumps of ``OrderedDict``),
    ``evaluations.npz`` (as ``EvalCallback`` saves it) and one ``RANK.monitor.csv`` per entry of ``monitors``
    (episodes, or the file's raw text).

    :return: ``save_path``
    """
    (save_path / env).mkdir(parents=True)
    args = {"algo": algo, "env": env, "seed": seed, "n_timesteps": max(timesteps, default=0), "eval_freq": 500}
    args["eval_episodes"] = 2
    (save_path / env / "args.yml").write_text(yaml.dump(OrderedDict(sorted(args.items()))))
    (save_path / env / "config.yml").write_text(yaml.dump(OrderedDict([("n_envs", len(monitors) or 1)])))
    # per evaluation a row of episode returns (none: an empty file of the same shapes)
    results = np.asarray(results, dtype=float).reshape(len(timesteps), -1) if len(timesteps) else np.zeros((0, 2))
    steps, lengths = np.asarray(timesteps, dtype=np.int64), np.ones(results.shape, dtype=int)
    np.savez(save_path / "evaluations.npz", timesteps=steps, results=results, ep_lengths=lengths)
    for rank, monitor in enumerate(monitors):
        path = save_path / f"{rank}.monitor.csv"
        if isinstance(monitor, str):
            path.write_text(monitor)
        else:
            write_monitor(path, monitor, t_start=1000.0 + rank)
    return save_path


_EPISODES = [(10.0, 10, 0.5), (-3.5, 30, 1.25)]


@pytest.mark.parametrize(
    "monitors, episodes, without_episode",
    [
        ([[]] * 8, 0, 8),  # 8 envs, none finished an episode: only headers
        ([_EPISODES, [], [(1.0, 5, 0.1)]], 3, 1),  # one env of three finished none
        ([_EPISODES, ""], 2, 1),  # an empty file (not even the header)
        ([_EPISODES, '#{"t_start": 1000.0}\nr,l,t\n2.0,3'], 2, 1),  # a row cut short
        ([[(math.nan, 4, 0.2)]], 1, 0),  # a NaN return
        ([], None, None),  # no monitor file
    ],
)
def test_read_monitor(tmp_path: Path, monitors: list[Any], episodes: int | None, without_episode: int | None) -> None:
    write_zoo_run(tmp_path, [500], [[1.0]], monitors=monitors)
    result = collect_zoo_run(tmp_path)
    assert result["training_episodes"] == episodes and "error" not in result
    if episodes is None:
        assert "monitor" not in result
        return
    monitor = result["monitor"]
    assert monitor["envs"] == len(monitors) and monitor["envs_without_episode"] == without_episode
    assert len(monitor["returns"]) == len(monitor["lengths"]) == len(monitor["t"]) == episodes
    assert monitor["t"] == sorted(monitor["t"])
    if all(isinstance(m, list) for m in monitors) and episodes:
        # well-formed files: the episodes SB3's load_results reads, time from the earliest t_start
        frame = load_results(str(tmp_path))
        assert monitor["lengths"] == frame["l"].tolist() and monitor["t"] == pytest.approx(frame["t"].tolist())
        np.testing.assert_array_equal(monitor["returns"], frame["r"].to_numpy())


def _summary_of(results: list[dict[str, Any]], threshold: float = 475.0) -> dict[str, Any]:
    return summarize(results, {"CartPole-v1": threshold}, {"CartPole-v1": {"mean": 22.0}}, reps=50)


def compare_data(summary: dict[str, Any], results: list[dict[str, Any]], failed: list[dict[str, Any]]) -> dict[str, Any]:
    """The content of a compare.json around ``summary``."""
    settings = {"n_timesteps": 2000, "eval_freq": 500, "eval_episodes": 2, "extra_args": [], "bootstrap_reps": 50}
    return {
        "command": "sb3-course compare ...",
        "date": "today",
        "machine": "here",
        "versions": {},
        "settings": {**settings, "bootstrap_seed": 0},
        "thresholds": {"CartPole-v1": {"value": 475.0, "source": "--threshold"}},
        "summary": summary,
        "runs": results,
        "failed": failed,
    }


def test_one_evaluation_one_seed(tmp_path: Path) -> None:
    (result,) = from_logs([write_zoo_run(tmp_path / "run", [500], [[30.0, 40.0]])])
    summary = _summary_of([result])
    a2c = summary["envs"]["CartPole-v1"]["algos"]["a2c"]
    assert a2c["final_return"] == {"iqm": 35.0, "ci": [35.0, 35.0], "median": 35.0, "mean": 35.0, "n_runs": 1}
    assert a2c["curve"]["timesteps"] == [500] and a2c["curve"]["iqm"] == [35.0]
    # the threshold never reached
    assert a2c["steps_to_threshold"] == {"reached": 0, "n_runs": 1, "median": None, "iqm": None}
    assert a2c["per_seed"][0]["steps_to_threshold"] is None and not a2c["per_seed"][0]["stable"]
    assert "| a2c | 1 | 35.0 [35.0, 35.0] | 35.0 | 35.0 | - / - (0/1) |" in markdown(compare_data(summary, [result], []))


def test_non_finite_returns(tmp_path: Path) -> None:
    """A NaN or infinite return in a seed's last evaluation: that seed has no final return, the others count."""
    finals = {0: [100.0, 120.0], 1: [math.nan, 50.0], 2: [math.inf, 10.0], 3: [200.0, 220.0]}
    folders = [
        write_zoo_run(tmp_path / f"seed_{s}", [500, 1000], [[480.0, 490.0], last], seed=s) for s, last in finals.items()
    ]
    results = sorted(from_logs(folders), key=lambda r: r["seed"])
    summary = _summary_of(results)
    a2c = summary["envs"]["CartPole-v1"]["algos"]["a2c"]
    assert [s["final_return"] for s in a2c["per_seed"]] == [110.0, None, None, 210.0]
    assert a2c["no_final_return"] == [1, 2] and a2c["final_return"]["n_runs"] == 2
    assert a2c["final_return"]["iqm"] == pytest.approx(160.0)
    # the first evaluation (485 for every seed) reached the threshold; the curve has no value at the second
    assert a2c["steps_to_threshold"]["reached"] == 4 and a2c["curve"]["iqm"] == [485.0, None]
    data = compare_data(summary, results, [])
    write_report(tmp_path / "out", data)
    # strict JSON: null for the NaN and the inf
    text = (tmp_path / "out" / "compare.json").read_text()
    assert json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in compare.json"))["runs"][1]["evaluations"][
        "results"
    ][1] == [None, 50.0]
    assert "a2c seed 1 has no final return" in (tmp_path / "out" / "compare.md").read_text()


def test_seeds_on_other_evaluation_grids(tmp_path: Path) -> None:
    """The curve is on the timesteps all seeds evaluated at: every 500, every 1000, and one that stopped at 1000."""
    grids = {0: [500, 1000, 1500, 2000], 1: [1000, 2000], 2: [500, 1000]}
    folders = [
        write_zoo_run(tmp_path / f"seed_{seed}", grid, [[float(t + seed)] for t in grid], seed=seed)
        for seed, grid in grids.items()
    ]
    results = sorted(from_logs(folders), key=lambda r: r["seed"])
    curve = _summary_of(results)["envs"]["CartPole-v1"]["algos"]["a2c"]["curve"]
    # at 1000 the seeds' returns are 1000, 1001, 1002: the IQM of three (the middle 1.5 of them) is 1001
    assert curve["timesteps"] == [1000] and curve["iqm"] == [pytest.approx(1001.0)]
    assert curve["n_seeds"] == 3 and curve["evaluations_left_out"] == 8 - 3
    data = compare_data(_summary_of(results), results, [])
    assert "the curve is on the 1 evaluation timesteps that all 3 seeds share (5 evaluations" in markdown(data)


def test_from_logs_reads_every_run(tmp_path: Path) -> None:
    """Through the command: a run with no evaluation is a failure, reported with the others; the others are read."""
    write_zoo_run(tmp_path / "logs" / "a2c" / "CartPole-v1_1", [500, 1000], [[20.0], [30.0]], monitors=[[], []])
    write_zoo_run(tmp_path / "logs" / "a2c" / "CartPole-v1_2", [], [], seed=1)
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match="1 of 2 runs failed"):
        main(PROG, ["--from-logs", str(tmp_path / "logs"), "--out", str(out), "--bootstrap-reps", "20"])
    data = json.loads((out / "compare.json").read_text())
    (failure,) = data["failed"]
    assert failure["seed"] == 1 and "holds no evaluation" in failure["error"]
    (run,) = data["runs"]
    assert run["training_episodes"] == 0 and run["wall_s"] is None
    text = (out / "compare.md").read_text()
    assert "a2c seed 0 finished no training episode" in text and "## Failed runs" in text


# ----- the priority of the training, the progress line -----


def test_training_runs_at_the_given_nice_value(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The training subprocess runs at the nice value it is given, not at the one it inherits."""
    here = current_niceness()
    if here is None or here >= 18:
        pytest.skip("no nice values here, or no room to raise this process's")
    command = [sys.executable, "-c", "import os; print(os.getpriority(os.PRIO_PROCESS, 0))"]
    with open(tmp_path / "log", "w") as log:
        returncode, ran_at = run_subprocess(command, log, dict(os.environ), niceness=here + 2)
    assert returncode == 0 and ran_at == here + 2 and (tmp_path / "log").read_text().strip() == str(here + 2)
    assert current_niceness() == here  # this process's is unchanged
    # refused (EPERM, as a user lowering a nice value): the child keeps the inherited one, and the parent knows it
    monkeypatch.setattr(os, "setpriority", lambda *args: (_ for _ in ()).throw(PermissionError(1, "not permitted")))
    with open(tmp_path / "log", "w") as log:
        returncode, ran_at = run_subprocess(command, log, dict(os.environ), niceness=here + 2)
    assert returncode == 0 and ran_at == here and (tmp_path / "log").read_text().strip() == str(here)


class _FakeExecutor:
    """Yields the given results, each run said to start first."""

    def __init__(self, results: list[dict[str, Any]]) -> None:
        self.results = results

    def run(self, runs: Sequence[tuple[RunSpec, Path]], on_start: Any = None) -> Any:
        for (spec, _), result in zip(runs, self.results, strict=True):
            if on_start is not None:
                on_start(spec)
            yield spec, result


def test_priority_warning_said_once(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    specs = [RunSpec("a2c", "CartPole-v1", seed, 1000, 500, 2) for seed in (0, 1)]
    warning = "the training ran at nice value 15, not at compare's 0: ..."
    results = [{"algo": "a2c", "env": "CartPole-v1", "seed": s.seed, "priority_warning": warning} for s in specs]
    done, failures = train_all(specs, tmp_path, _FakeExecutor(results), ships_results=True)
    assert len(done) == 2 and failures == []
    assert capsys.readouterr().err.count(f"warning: {warning}") == 1
    assert all(run["priority_warning"] == warning for run in done)  # kept in each run's result


def test_progress_says_runs_wait_for_a_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_course.compare.progress import RunsProgress, runs_status

    assert runs_status(2, 3) == "2 training, 3 waiting for a CPU"
    assert runs_status(1, 0, last="a2c CartPole-v1 seed 0") == "1 training; last done: a2c CartPole-v1 seed 0"
    # one job for three runs: while the first trains, two wait
    specs = [RunSpec("a2c", "CartPole-v1", seed, 1000, 500, 2) for seed in range(3)]
    progress = RunsProgress(len(specs))
    assert progress.status() == "0 training, 3 waiting for a CPU"
    seen = []

    def run_training(spec: RunSpec, folder: Path) -> dict[str, Any]:
        seen.append(progress.status())
        return {}

    monkeypatch.setattr(executors_module, "run_training", run_training)
    runs = [(spec, spec.folder(tmp_path)) for spec in specs]
    done = []
    for spec, _ in executors_module.LocalExecutor(jobs=1).run(runs, on_start=progress.started):
        progress.finished(spec)
        done.append(spec)
    progress.close()
    # (a run's thread takes the next run before the one it finished is counted: "training" may include it)
    assert seen[0] == "1 training, 2 waiting for a CPU"
    assert ["waiting" in status.split(";")[0] for status in seen] == [True, True, False]
    assert "1 waiting for a CPU" in seen[1]
    # (runs already finished when the loop asks come in any order: the last one yielded is the last done)
    assert progress.status() == f"0 training; last done: a2c CartPole-v1 seed {done[-1].seed}"
