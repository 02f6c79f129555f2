"""
``sb3-course compare``: train every (algo, env, seed) through ``sb3-course train`` with the same evaluation settings
and each algorithm's shipped hyperparameters, then report the final returns' IQM with bootstrap confidence
intervals, steps to the threshold, stability, probability of improvement and performance profiles (rliable).
See the README's "Comparing against the reference implementations" and docs/compare.md.
"""

import argparse
import contextlib
import datetime
import json
import os
import platform
import shlex
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_course.launcher import registry
from sb3_course.launcher.zoo import register_with_zoo

if TYPE_CHECKING:
    from sb3_course.compare.executors import Executor
    from sb3_course.compare.runs import RunSpec

HELP = "train algorithms over seeds and envs, report IQMs with bootstrap CIs (rliable)"

# what compare sets itself in every run: a pass-through argument cannot change it
_OWN_TRAIN_OPTIONS = ("--algo", "--env", "--seed", "-f", "--log-folder")
_VERSIONS = ("sb3-course", "stable-baselines3", "sb3-contrib", "rl-zoo3", "torch", "gymnasium", "numpy", "rliable")


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        # no abbreviations: the arguments compare does not know go to sb3-course train as they are
        allow_abbrev=False,
        epilog="Any other argument (-params ..., --conf-file ..., --n-eval-envs ...) is passed to every sb3-course train.",
    )
    parser.add_argument("--envs", nargs="+", metavar="ENV", help="environment ids")
    parser.add_argument("--algos", nargs="+", metavar="ALGO", help="algorithms (any name of `sb3-course train --algo`)")
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, metavar="N", help="run seeds 0 ... N-1")
    seeds.add_argument("--seed-list", type=int, nargs="+", metavar="S", help="run these seeds")
    parser.add_argument("-n", "--n-timesteps", type=int, default=None, help="budget of every run (default: shipped)")
    parser.add_argument("--eval-freq", type=int, default=25000, help="evaluate every F steps (the zoo's default)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation (the zoo's default)")
    parser.add_argument(
        "--threshold",
        nargs="+",
        default=[],
        metavar="[ENV=]T",
        help="return that counts as solved, for every env or per env (default: the env spec's reward_threshold)",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="runs at once (local executor, local Ray)")
    parser.add_argument("--executor", choices=("local", "ray"), default="local", help="where the runs train")
    parser.add_argument("--ray-address", default=None, help="Ray cluster to use (default: a local Ray runtime)")
    parser.add_argument("--out", default="logs/compare", help="output folder (its runs/ are reused when resuming)")
    parser.add_argument("--from-logs", nargs="+", metavar="DIR", help="report on existing zoo log folders, no training")
    parser.add_argument(
        "--check",
        metavar="REFERENCE",
        help="fail if an IQM falls below the reference's CI (a compare.json, or a shipped reference: cartpole_pg, ...)",
    )
    # (defaults None: compare.stats' REPS and SEED, set after parsing, its modules import SB3 and rliable)
    parser.add_argument("--bootstrap-reps", type=int, default=None, help="bootstrap replications of the CIs")
    parser.add_argument("--bootstrap-seed", type=int, default=None, help="seed of the bootstrap")
    return parser


def _thresholds(parser: argparse.ArgumentParser, values: list[str], envs: list[str]) -> dict[str, dict[str, Any]]:
    """:return: per env, ``value`` and ``source`` of its threshold, from ``--threshold`` or the env's spec"""
    import gymnasium as gym

    given: dict[str | None, float] = {}
    for value in values:
        env, _, number = value.rpartition("=")
        try:
            given[env or None] = float(number)
        except ValueError:
            parser.error(f"--threshold {value!r}: expected a number T or ENV=T")
    thresholds = {}
    for env in envs:
        if env in given or None in given:
            thresholds[env] = {"value": given.get(env, given.get(None)), "source": "--threshold"}
            continue
        try:
            spec_threshold = gym.spec(env).reward_threshold
        except gym.error.Error as error:
            parser.error(f"unknown env {env!r}: {error}")
        if spec_threshold is None:
            parser.error(f"{env} has no reward_threshold in its spec: give --threshold {env}=VALUE")
        thresholds[env] = {"value": float(spec_threshold), "source": "the env spec's reward_threshold"}
    return thresholds


def _random_scores(
    parser: argparse.ArgumentParser, envs: list[str], out: Path, thresholds: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    """:return: per env, the random policy's score (before training: a threshold equal to it cannot normalise)"""
    from sb3_course.compare.random_scores import random_scores

    scores = random_scores(envs, out)
    for env in envs:
        if thresholds[env]["value"] == scores[env]["mean"]:
            parser.error(
                f"the threshold of {env} ({thresholds[env]['value']:g}) is the random policy's mean return: normalised "
                "scores (random 0, threshold 1) need another --threshold"
            )
    return scores


def _executor(prog: str, args: argparse.Namespace) -> "Executor":
    from sb3_course.compare.executors import LocalExecutor, RayExecutor

    if args.executor == "local":
        return LocalExecutor(args.jobs)
    try:
        return RayExecutor(args.ray_address, num_cpus=args.jobs)
    except ImportError as error:
        raise SystemExit(f"{prog}: {error}") from None


def _specs(args: argparse.Namespace, extra: list[str]) -> "list[RunSpec]":
    from sb3_course.compare.runs import RunSpec

    seeds = range(args.seeds) if args.seeds is not None else dict.fromkeys(args.seed_list)
    # seed by seed, the algorithms side by side: with J jobs those being compared train under the same load
    return [
        RunSpec(algo, env, seed, args.n_timesteps, args.eval_freq, args.eval_episodes, tuple(extra))
        for seed in seeds
        for env in dict.fromkeys(args.envs)
        for algo in dict.fromkeys(args.algos)
    ]


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        cpu = names[0] if names else cpu
    return f"{cpu}, {os.cpu_count()} CPUs, {platform.platform()}"


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in _VERSIONS:
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    return versions


def _setting(args_value: Any, results: list[dict[str, Any]], key: str) -> Any:
    # with --from-logs, what the runs used (a list when they differ)
    if args_value is not None:
        return args_value
    values = sorted({r.get(key) for r in results}, key=str)
    return values[0] if len(values) == 1 else values


def _logged_results(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[dict[str, Any]]:
    """:return: the results of the zoo runs under ``--from-logs``, those of ``--envs`` / ``--algos`` / seeds if given"""
    from sb3_course.compare.runs import from_logs

    results = from_logs([Path(folder) for folder in args.from_logs])
    seeds = None if args.seeds is None and args.seed_list is None else set(args.seed_list or range(args.seeds))
    results = [
        r
        for r in results
        if (args.envs is None or r["env"] in args.envs)
        and (args.algos is None or r["algo"] in args.algos)
        and (seeds is None or r["seed"] in seeds)
    ]
    if not results:
        parser.error(f"no zoo run (evaluations.npz with its args.yml) under {', '.join(args.from_logs)}")
    return results


def _check_training_args(parser: argparse.ArgumentParser, args: argparse.Namespace, extra: list[str]) -> None:
    missing = [f"--{name}" for name in ("envs", "algos") if getattr(args, name) is None]
    if args.seeds is None and args.seed_list is None:
        missing.append("--seeds (or --seed-list)")
    if missing:
        parser.error(f"the following arguments are required without --from-logs: {', '.join(missing)}")
    from rl_zoo3.utils import ALGOS

    unknown = [algo for algo in args.algos if algo not in ALGOS]
    if unknown:
        parser.error(f"unknown --algos {', '.join(unknown)}; available: {', '.join(sorted(ALGOS))}")
    if not any(arg == "-conf" or arg.startswith("--conf") for arg in extra):
        for algo in args.algos:
            found = registry.algorithm(algo)
            if found is not None and found.plugin is not None and found.plugin.conf_file() is None:
                parser.error(
                    f"--algos {algo} ships no hyperparameters ({found.source}): compare trains each algorithm "
                    "with its own (a plugin gives them as AlgorithmPlugin(hyperparams=...))"
                )


def run(prog: str, argv: list[str]) -> None:
    """
    Entry point of ``sb3-course compare``: the plugins' algorithms (ours among them) registered with the zoo once its
    arguments are parsed.

    :param prog: program name shown in usage and errors
    :param argv: the arguments after ``compare``
    """
    parser = _parser(prog)
    args, extra = parser.parse_known_args(argv)
    # (--from-logs trains nothing: the algorithms it reports on need not be importable here)
    register_with_zoo(*(args.algos or [] if args.from_logs is None else []))
    # an ad hoc package.module:Class as the zoo names its runs and folders (package.module.Class)
    args.algos = None if args.algos is None else [registry.zoo_name(algo) for algo in args.algos]
    from sb3_course.common.eval_bound import eval_max_episode_steps_default
    from sb3_course.compare import stats
    from sb3_course.compare.report import check, check_markdown, write_report
    from sb3_course.compare.summary import summarize
    from sb3_course.compare.training import train_all
    from sb3_course.launcher.eval_limit import pop_eval_max_episode_steps

    args.bootstrap_reps = stats.REPS if args.bootstrap_reps is None else args.bootstrap_reps
    args.bootstrap_seed = stats.SEED if args.bootstrap_seed is None else args.bootstrap_seed
    # the runs' bound on an evaluation episode (passed on to train) bounds the random policy's episodes too
    eval_bound = eval_max_episode_steps_default(pop_eval_max_episode_steps(prog, extra)[0])
    out, logged = Path(args.out), args.from_logs is not None
    if args.ray_address is not None and args.executor != "ray":
        parser.error("--ray-address needs --executor ray")
    for name in ("seeds", "n_timesteps", "eval_freq", "eval_episodes", "jobs", "bootstrap_reps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1 (got {getattr(args, name)})")
    own = [arg for arg in extra if arg.split("=")[0] in _OWN_TRAIN_OPTIONS]
    if own:
        parser.error(f"compare sets {', '.join(own)} itself: use --algos, --envs, --seeds/--seed-list, --out")
    if logged and extra:
        parser.error(f"--from-logs trains nothing, so it takes no sb3-course train arguments: {shlex.join(extra)}")
    reference = None
    if args.check is not None:
        from sb3_course.compare.references import reference_file, shipped_references

        reference_path = reference_file(args.check)
        if reference_path is None:
            parser.error(f"--check {args.check}: no such file, nor a shipped reference ({', '.join(shipped_references())})")
        reference = json.loads(reference_path.read_text())
    failures: list[dict[str, Any]] = []
    if logged:
        results = _logged_results(parser, args)
        # a run whose evaluations.npz holds no evaluation or cannot be read: failed, reported with the others
        failures = [r for r in results if "error" in r]
        results = [r for r in results if "error" not in r]
        envs = list(dict.fromkeys(r["env"] for r in [*results, *failures]))
        thresholds = _thresholds(parser, args.threshold, envs)
        with eval_bound:
            scores = _random_scores(parser, envs, out, thresholds)
    else:
        _check_training_args(parser, args, extra)
        envs = list(dict.fromkeys(args.envs))
        thresholds = _thresholds(parser, args.threshold, envs)
        executor = _executor(prog, args)
        with eval_bound:
            scores = _random_scores(parser, envs, out, thresholds)
        results, failures = train_all(_specs(args, extra), out, executor, ships_results=args.executor == "ray")
    data: dict[str, Any] = {
        "command": f"{prog} {shlex.join(argv)}",
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": _machine(),
        "versions": _versions(),
        "settings": {
            "n_timesteps": _setting(None if logged else args.n_timesteps, results, "n_timesteps"),
            "eval_freq": _setting(None if logged else args.eval_freq, results, "eval_freq"),
            "eval_episodes": _setting(None if logged else args.eval_episodes, results, "eval_episodes"),
            "extra_args": extra,
            "bootstrap_reps": args.bootstrap_reps,
            "bootstrap_seed": args.bootstrap_seed,
        },
        "thresholds": thresholds,
        "random_scores": scores,
    }
    value_of = {env: threshold["value"] for env, threshold in thresholds.items()}
    data["summary"] = summarize(results, value_of, data["random_scores"], args.bootstrap_reps, args.bootstrap_seed)
    data["runs"], data["failed"] = results, failures
    if reference is not None:
        data["check"] = check(data, reference, args.check)
    write_report(out, data)
    print(f"Wrote {out / 'compare.md'}, compare.json, curves.png and profile.png")
    errors = []
    if failures:
        errors.append(f"{len(failures)} of {len(failures) + len(results)} runs failed (see {out / 'compare.md'})")
    if reference is not None:
        print(check_markdown(data["check"]))
        dropped = [f"{r['algo']} on {r['env']}" for r in data["check"]["rows"] if r["dropped"]]
        if dropped:
            errors.append(f"below the reference's 95% CI: {', '.join(dropped)}")
    if errors:
        raise SystemExit(f"{prog}: " + "; ".join(errors))
