"""
Regenerate the "Reference comparisons" section of docs/benchmarks.md from benchmarks/reference/*.json (the
``compare.json`` files written by ``benchmarks/reference.sh``), between its two marker comments.

    python benchmarks/reference_doc.py

Per reference: the command, date and machine, the table per env (final-return IQM with its CI, median, mean, steps to
the threshold, stable seeds, wall-clock), the probabilities of improvement, the curves, and a verdict line saying
where one of ours loses to a stock algorithm (probability of improvement's CI entirely below 0.5) or wins.
"""

import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "benchmarks" / "reference"
DOC = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- reference:begin (benchmarks/reference_doc.py) -->", "<!-- reference:end -->"
OURS = {"reinforce", "fqi", "qlearning", "sarsa", "expected_sarsa"}
ORDER = ["cartpole_pg", "cartpole_value", "cartpole_report", "cartpole_report2", "acrobot_pg", "acrobot_value"]
ORDER += ["frozenlake_tabular", "cliffwalking_tabular"]


def _number(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:,.{digits}f}"


def _steps(x: float | None) -> str:
    return "-" if x is None else f"{x:,.0f}"


def _verdicts(pairs: list[dict[str, Any]]) -> list[str]:
    lines = []
    for pair in pairs:
        x, y, (low, high) = pair["x"], pair["y"], pair["ci"]
        ours_x, ours_y = x in OURS, y in OURS
        if ours_x == ours_y:
            continue
        ours, stock, p, ci = (x, y, pair["p"], (low, high)) if ours_x else (y, x, 1 - pair["p"], (1 - high, 1 - low))
        if ci[1] < 0.5:
            lines.append(f"**{ours} loses to {stock}** (P({ours} > {stock}) = {p:.2f} [{ci[0]:.2f}, {ci[1]:.2f}])")
        elif ci[0] > 0.5:
            lines.append(f"{ours} beats {stock} (P({ours} > {stock}) = {p:.2f} [{ci[0]:.2f}, {ci[1]:.2f}])")
        else:
            lines.append(f"{ours} and {stock}: no clear difference (P({ours} > {stock}) = {p:.2f} [{ci[0]:.2f}, {ci[1]:.2f}])")
    return lines


def section(name: str, data: dict[str, Any]) -> str:
    settings = data["settings"]
    out = [f"### `{name}` ({data['date'][:10]})", "", "```bash", data["command"], "```", ""]
    out.append(f"{data['machine']}; " + ", ".join(f"{k} {v}" for k, v in data["versions"].items()) + ".")
    seeds = sorted({run["seed"] for run in data["runs"]})
    failed = f" **{len(data['failed'])} runs failed.**" if data["failed"] else ""
    out.append(f"Budget {settings['n_timesteps']:,} steps, {settings['eval_episodes']} evaluation episodes every "
               f"{settings['eval_freq']:,} steps; seeds {seeds} (not the tuning seeds); "
               f"{settings['bootstrap_reps']} bootstrap replications.{failed}")  # fmt: skip
    for env, summary in data["summary"]["envs"].items():
        out += ["", f"{env}: threshold {_number(summary['threshold'])}, random policy {_number(summary['random_score'])}.", ""]
        out.append(
            "| algo | final return IQM [95% CI] | median | mean | steps to threshold: median / IQM (n) | stable | wall (s) |"
        )
        out.append("|---|---|---|---|---|---|---|")
        # (returns of order 1, FrozenLake's, get 3 decimals)
        digits = 3 if abs(summary["threshold"]) < 10 else 1
        for algo, stats in summary["algos"].items():
            final, steps, stable = stats["final_return"], stats["steps_to_threshold"], stats["stable"]
            low, high = final["ci"]
            out.append(
                f"| {algo} | {_number(final['iqm'], digits)} [{_number(low, digits)}, {_number(high, digits)}] | "
                f"{_number(final['median'], digits)} | {_number(final['mean'], digits)} | "
                f"{_steps(steps['median'])} / {_steps(steps['iqm'])} "
                f"({steps['reached']}/{steps['n_runs']}) | {stable['n']}/{stable['n_runs']} | {stats['wall_s']:.0f} |"
            )
    verdicts = _verdicts(data["summary"]["aggregate"]["probability_of_improvement"])
    if verdicts:
        out += ["", "Ours against the reference implementations (final return): " + "; ".join(verdicts) + "."]
    out += ["", f"![{name} curves](../benchmarks/reference/{name}-curves.png)", ""]
    return "\n".join(out)


def main() -> None:
    names = [name for name in ORDER if (REFERENCE / f"{name}.json").is_file()]
    names += sorted(path.stem for path in REFERENCE.glob("*.json") if path.stem not in names)
    body = [BEGIN, ""]
    for name in names:
        body.append(section(name, json.loads((REFERENCE / f"{name}.json").read_text())))
    body.append(END)
    doc = DOC.read_text()
    start, end = doc.index(BEGIN), doc.index(END) + len(END)
    DOC.write_text(doc[:start] + "\n".join(body) + doc[end:])
    print(f"{DOC}: {len(names)} reference comparisons")


if __name__ == "__main__":
    main()
