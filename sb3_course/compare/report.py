"""
The outputs of ``sb3-course compare``: ``compare.md`` (the tables), ``compare.json`` (every number, per seed too),
``curves.png`` (evaluation curves: IQM over seeds with its 95% CI band, one panel per env), ``profile.png`` (the
performance profile of the normalised scores), and the ``--check`` against a reference ``compare.json``.
A number the summary has not (None: no run with a finite final return, a threshold never reached) is written ``-``.
"""

import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_course.common.interrupt import atomic_path
from sb3_course.compare.readers import finite_or_none


def _number(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _ci(block: dict[str, Any], digits: int = 1) -> str:
    low, high = block["ci"]
    return f"{_number(block['iqm'], digits)} [{_number(low, digits)}, {_number(high, digits)}]"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return [*lines, *("| " + " | ".join(row) + " |" for row in rows), ""]


def _pair_rows(pairs: list[dict[str, Any]]) -> list[list[str]]:
    return [[p["x"], p["y"], f"{_number(p['p'], 2)} [{_number(p['ci'][0], 2)}, {_number(p['ci'][1], 2)}]"] for p in pairs]


def _notes(block: dict[str, Any]) -> list[str]:
    """The runs the tables cannot show: no training episode, no final return, curves on fewer evaluations."""
    notes = []
    for algo, numbers in block["algos"].items():
        notes += [
            f"- {algo} seed {seed} finished no training episode (a budget shorter than an episode of each of its envs): "
            "its evaluations count."
            for seed in numbers.get("no_training_episode", [])
        ]
        notes += [
            f"- {algo} seed {seed} has no final return (its last evaluation has no episode, or a return that is not "
            "finite): left out of the final-return statistics."
            for seed in numbers.get("no_final_return", [])
        ]
        curve = numbers["curve"]
        if curve.get("evaluations_left_out"):
            notes.append(
                f"- {algo}: the curve is on the {len(curve['timesteps'])} evaluation timesteps that all "
                f"{curve['n_seeds']} seeds share ({curve['evaluations_left_out']} evaluations of single seeds left out)."
            )
    return [*notes, ""] if notes else []


def _env_section(env: str, block: dict[str, Any], source: str) -> list[str]:
    threshold = block["threshold"]
    lines = [
        f"## {env}",
        "",
        f"Threshold {threshold:g} ({source}); the random policy scores {block['random_score']:.1f}. Final return: the "
        "mean return of the last evaluation; IQM [95% stratified bootstrap CI] over seeds.",
        "",
    ]
    rows = []
    for algo, numbers in block["algos"].items():
        final, steps, stable = numbers["final_return"], numbers["steps_to_threshold"], numbers["stable"]
        steps_text = f"{_number(steps['median'], 0)} / {_number(steps['iqm'], 0)} ({steps['reached']}/{steps['n_runs']})"
        rows.append(
            [
                algo,
                str(final["n_runs"]),
                _ci(final),
                _number(final["median"]),
                _number(final["mean"]),
                steps_text,
                f"{stable['n']}/{stable['n_runs']}",
                _number(numbers["wall_s"], 0),
                _number(numbers["fps"], 0),
            ]
        )
    header = ["algo", "seeds", "final return IQM [95% CI]", "median", "mean"]
    header += [f"steps to {threshold:g}: median / IQM (seeds)", "stable (last 3 evals)", "wall-clock (s)", "fps"]
    lines += _table(header, rows)
    lines += _notes(block)
    if block["probability_of_improvement"]:
        lines += ["Probability of improvement of the final return, P(X > Y) [95% CI]:", ""]
        lines += _table(["X", "Y", "P(X > Y)"], _pair_rows(block["probability_of_improvement"]))
    seed_rows = [
        [
            algo,
            str(s["seed"]),
            _number(s["final_return"]),
            _number(s["steps_to_threshold"], 0),
            "yes" if s["stable"] else "no",
            str(s.get("evaluations", "-")),
            "-" if s.get("training_episodes") is None else str(s["training_episodes"]),
        ]
        for algo, numbers in block["algos"].items()
        for s in numbers["per_seed"]
    ]
    lines += ["<details><summary>per seed</summary>", ""]
    header = ["algo", "seed", "final return", f"steps to {threshold:g}", "stable", "evaluations", "training episodes"]
    lines += _table(header, seed_rows)
    return [*lines, "</details>", ""]


def _aggregate_section(aggregate: dict[str, Any]) -> list[str]:
    lines = [
        "## All envs, normalised",
        "",
        f"Envs: {', '.join(aggregate['envs'])}. Normalised final return: 0 for the random policy, 1 at the threshold; "
        "IQM over all runs of all envs [95% CI, runs resampled within each env].",
        "",
    ]
    rows = [
        [algo, str(b["n_runs"]), _ci(b, 2), _number(b["median"], 2), _number(b["mean"], 2)]
        for algo, b in aggregate["algos"].items()
    ]
    lines += _table(["algo", "seeds", "IQM [95% CI]", "median", "mean"], rows)
    if aggregate["probability_of_improvement"]:
        lines += ["Probability of improvement, averaged over envs:", ""]
        lines += _table(["X", "Y", "P(X > Y)"], _pair_rows(aggregate["probability_of_improvement"]))
    return lines


def markdown(data: dict[str, Any]) -> str:
    """
    :param data: the content of ``compare.json`` (with its ``check`` when ``--check`` was given)
    :return: the text of ``compare.md``
    """
    versions = ", ".join(f"{name} {version}" for name, version in data["versions"].items())
    lines = ["# sb3-course compare", "", "```", data["command"], "```", ""]
    lines += [f"{data['date']}; {data['machine']}; {versions}.", ""]
    settings = data["settings"]
    budget = settings["n_timesteps"]
    budget = f"{budget} steps" if isinstance(budget, int) else f"each algorithm's shipped n_timesteps ({budget})"
    lines += [
        f"Budget {budget}; an evaluation of {settings['eval_episodes']} episodes every {settings['eval_freq']} steps; "
        f"{settings['bootstrap_reps']} bootstrap replications (seed {settings['bootstrap_seed']}).",
        "",
    ]
    for env, block in data["summary"]["envs"].items():
        lines += _env_section(env, block, data["thresholds"][env]["source"])
    if data["summary"]["aggregate"]["algos"]:
        lines += _aggregate_section(data["summary"]["aggregate"])
    lines += ["![evaluation curves](curves.png)", "", "![performance profile](profile.png)", ""]
    if data["failed"]:
        lines += ["## Failed runs", ""]
        for run in data["failed"]:
            lines += [f"- {run['algo']} on {run['env']}, seed {run['seed']}: {run['error']}"]
        lines += [""]
    if "check" in data:
        lines += [*check_markdown(data["check"]).splitlines(), ""]
    return "\n".join(lines)


def _colors(algos: list[str]) -> dict[str, Any]:
    import seaborn as sns

    return dict(zip(algos, sns.color_palette("colorblind", n_colors=len(algos)), strict=True))


def plot_curves(summary: dict[str, Any], path: Path) -> None:
    """``curves.png``: per env, each algorithm's IQM over seeds of the evaluation return, with its 95% CI band."""
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    envs = summary["envs"]
    algos = list(dict.fromkeys(algo for block in envs.values() for algo in block["algos"]))
    colors = _colors(algos)
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.5), squeeze=False)
    for ax, (env, block) in zip(axes[0], envs.items(), strict=True):
        for algo, numbers in block["algos"].items():
            curve = numbers["curve"]
            if not curve["timesteps"]:
                continue
            # None (a seed without a mean return there): a gap in the line
            plot_utils.plot_sample_efficiency_curve(
                np.asarray(curve["timesteps"]),
                {algo: np.asarray(curve["iqm"], dtype=float)},
                {algo: np.asarray(curve["ci"], dtype=float)},
                algorithms=[algo],
                colors=colors,
                ax=ax,
                xlabel="timesteps",
                ylabel="evaluation return (IQM over seeds)",
                labelsize="large",
                ticklabelsize="medium",
            )
        ax.axhline(block["threshold"], color="grey", linestyle="--", linewidth=1, label="threshold")
        ax.set_title(env)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_profile(aggregate: dict[str, Any], path: Path) -> None:
    """``profile.png``: the fraction of runs (all envs) whose normalised final return exceeds tau, with its CI."""
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    profile = aggregate["profile"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if profile is not None:
        taus = np.asarray(profile["taus"])
        algos = list(profile["algos"])
        plot_utils.plot_performance_profiles(
            {algo: np.asarray(p["fraction"]) for algo, p in profile["algos"].items()},
            taus,
            performance_profile_cis={algo: np.asarray(p["ci"]) for algo, p in profile["algos"].items()},
            colors=_colors(algos),
            ax=ax,
            xlabel=r"normalised final return $\tau$ (random 0, threshold 1)",
            ylabel=r"fraction of runs with score $> \tau$",
            labelsize="large",
            ticklabelsize="medium",
            legend=True,
            legendsize="medium",
        )
    ax.set_title(f"performance profile: {', '.join(aggregate['envs'])}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


_SAME_SETTINGS = ("n_timesteps", "eval_freq", "eval_episodes", "extra_args")


def check(data: dict[str, Any], reference: dict[str, Any], reference_path: str) -> dict[str, Any]:
    """
    Compare with a reference ``compare.json``: an algorithm has dropped on an env when its final-return IQM is below
    the lower bound of the reference's 95% CI, or when it has none (no seed with a final return).

    :param data: the content of this comparison's ``compare.json``
    :param reference: the content of the reference's
    :param reference_path: where the reference was read from
    :return: ``reference`` (the path), ``rows`` (one per (env, algo) in both: ``env``, ``algo``, ``iqm``,
        ``reference_iqm``, ``reference_ci``, ``dropped``) and ``settings_differ`` (the settings that are not the
        reference's: then the numbers are not comparable)
    """
    differ = [
        f"{name}: {data['settings'].get(name)} here, {reference['settings'].get(name)} in the reference"
        for name in _SAME_SETTINGS
        if data["settings"].get(name) != reference.get("settings", {}).get(name)
    ]
    rows = []
    for env, block in data["summary"]["envs"].items():
        reference_algos = reference["summary"]["envs"].get(env, {}).get("algos", {})
        for algo, numbers in block["algos"].items():
            if algo in reference_algos:
                iqm, reference_final = numbers["final_return"]["iqm"], reference_algos[algo]["final_return"]
                low = reference_final["ci"][0]
                rows.append(
                    {
                        "env": env,
                        "algo": algo,
                        "iqm": iqm,
                        "reference_iqm": reference_final["iqm"],
                        "reference_ci": reference_final["ci"],
                        # no final return now, where the reference had one, is a drop too
                        "dropped": low is not None and (iqm is None or iqm < low),
                    }
                )
    return {"reference": reference_path, "rows": rows, "settings_differ": differ}


def check_markdown(result: dict[str, Any]) -> str:
    """:return: the table of a ``--check`` (see :func:`check`)"""
    rows = result["rows"]
    lines = [f"## Check against {result['reference']}", ""]
    lines += [f"Not the reference's settings, {difference}." for difference in result["settings_differ"]]
    if not rows:
        return "\n".join([*lines, "No (env, algo) in common with the reference."])
    table = [
        [
            r["env"],
            r["algo"],
            _number(r["iqm"]),
            f"{_number(r['reference_iqm'])} [{_number(r['reference_ci'][0])}, {_number(r['reference_ci'][1])}]",
            "**dropped**" if r["dropped"] else "ok",
        ]
        for r in rows
    ]
    return "\n".join([*lines, *_table(["env", "algo", "IQM now", "reference IQM [95% CI]", ""], table)])


def _dumps(data: dict[str, Any]) -> str:
    # indented, except each run on one line: their per-episode lists would take a line per number; strict JSON, a
    # non-finite number (a NaN or infinite return) written as null
    data = finite_or_none(data)
    head = json.dumps({key: value for key, value in data.items() if key != "runs"}, indent=1, allow_nan=False)
    runs = ",\n  ".join(json.dumps(run, allow_nan=False) for run in data.get("runs", []))
    return head.removesuffix("\n}") + f',\n "runs": [\n  {runs}\n ]\n}}\n'


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON, atomically (a temporary file, then a rename)."""
    with atomic_path(path) as temporary:
        temporary.write_text(_dumps(data))


def write_report(out: Path, data: dict[str, Any]) -> None:
    """
    Write ``compare.json``, ``compare.md``, ``curves.png`` and ``profile.png`` in ``out``.

    :param out: the comparison's folder
    :param data: the content of ``compare.json``
    """
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "compare.json", data)
    (out / "compare.md").write_text(markdown(data))
    if data["summary"]["envs"]:
        plot_curves(data["summary"], out / "curves.png")
        plot_profile(data["summary"]["aggregate"], out / "profile.png")
