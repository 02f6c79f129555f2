"""
Train algorithms over several seeds through the real launcher (``sb3-course train``) and summarise the zoo's own
evaluations (``evaluations.npz``: greedy episodes every ``--eval-freq`` steps).

    python benchmarks/zoo_runs.py --env CartPole-v1 --algos reinforce --seeds 0 1 2 3 4 \\
        --n-timesteps 100000 --eval-freq 5000 --eval-episodes 10 --threshold 475 --within 50000

For each run: the first evaluation whose mean reaches ``--threshold`` (and whether that is within ``--within``
steps), the last three evaluation means, the best one, and the wall-clock time of the whole command.
"""

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np


def run(algo: str, env: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    folder = Path(args.log_folder) / f"{algo}_{env}_{seed}"
    command = [
        sys.executable, "-m", "sb3_course", "train", "--algo", algo, "--env", env, "--seed", str(seed),
        "-n", str(args.n_timesteps), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
        "--num-threads", "1", "--verbose", "0", "-f", str(folder),
    ]  # fmt: skip
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if result.returncode != 0:
        return {"algo": algo, "seed": seed, "error": result.stderr[-2000:]}
    (evaluations,) = folder.glob(f"{algo}/{env}_*/evaluations.npz")
    data = np.load(evaluations)
    timesteps, means = data["timesteps"], data["results"].mean(axis=1)
    reached = timesteps[means >= args.threshold] if args.threshold is not None else []
    first = int(reached[0]) if len(reached) > 0 else None
    return {
        "algo": algo,
        "seed": seed,
        "first_at_threshold": first,
        "within": first is not None and args.within is not None and first <= args.within,
        "last3": [round(float(m), 1) for m in means[-3:]],
        "best": round(float(means.max()), 1),
        "wall_s": round(wall, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--algos", nargs="+", default=["reinforce"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--n-timesteps", type=int, required=True)
    parser.add_argument("--eval-freq", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--within", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--log-folder", default="logs/benchmarks")
    parser.add_argument("--reference", default=None, help="the wall-clock ratios are against it (default: the last one)")
    args = parser.parse_args()
    # seed by seed, so that with 2 jobs the algorithms being compared run side by side under the same load
    jobs = [(algo, seed) for seed in args.seeds for algo in args.algos]
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda job: run(job[0], args.env, job[1], args), jobs))
    for result in results:
        print(json.dumps(result))
    for algo in args.algos:
        runs = [r for r in results if r["algo"] == algo and "error" not in r]
        summary = {
            "algo": algo,
            "env": args.env,
            "runs": len(runs),
            "within": sum(r["within"] for r in runs),
            "last3_all_at_threshold": sum(args.threshold is not None and min(r["last3"]) >= args.threshold for r in runs),
            "mean_best": round(float(np.mean([r["best"] for r in runs])), 1) if runs else None,
            "mean_last": round(float(np.mean([r["last3"][-1] for r in runs])), 1) if runs else None,
            "mean_wall_s": round(float(np.mean([r["wall_s"] for r in runs])), 1) if runs else None,
        }
        print("SUMMARY", json.dumps(summary))
    reference = args.reference or args.algos[-1]
    walls = {r["algo"]: [] for r in results if "error" not in r}
    for r in results:
        if "error" not in r:
            walls[r["algo"]].append(r["wall_s"])
    for algo in args.algos:
        if algo != reference and walls.get(algo) and walls.get(reference):
            ratio = np.mean(walls[algo]) / np.mean(walls[reference])
            print(f"WALL RATIO {algo} / {reference}: {ratio:.3f} (mean wall-clock of the whole command, same run)")


if __name__ == "__main__":
    main()
