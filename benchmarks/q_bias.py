"""
Does the Q-function over-estimate? ``QValueBiasCallback`` on several algorithms and seeds, through the real launcher.

    python benchmarks/q_bias.py --env CartPole-v1 --algos dqn qrdqn fqi --seeds 0 1 2 --eval-freq 5000 --n-eval-episodes 5

Each run is ``sb3-course train`` with the algorithm's shipped hyperparameters (the zoo's yml for stock algorithms,
ours for ours) plus a yml ``callback:`` entry ``sb3_course.callbacks.QValueBiasCallback`` (the public API, as a user
writes it); the callback's one line per evaluation is parsed from the output. Bias = Q(s_t, a_t) - G_t over every
step of greedy episodes, with G_t the discounted return actually obtained: cut at the episode's end (``cut``), and,
from a second callback on the same episodes (same eval env, same seed), completed at a time-limit truncation with
the model's own estimate (``bootstrap_truncated=True``: ``boot``).
"""

import argparse
import json
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import yaml

from sb3_course.launcher.zoo import shipped_conf_file

LINE = re.compile(r"Eval num_timesteps=(\d+), Q bias=(-?[\d.]+) \+/- ([\d.]+), Q mean=(-?[\d.]+)")


def conf_with_callback(algo: str, env: str, args: argparse.Namespace) -> dict[str, Any]:
    path = shipped_conf_file(algo)
    entry = dict(yaml.safe_load(Path(path).read_text())[env])
    callback = {"eval_freq": args.eval_freq, "n_eval_episodes": args.n_eval_episodes, "verbose": 1}
    entry["callback"] = [
        {"sb3_course.callbacks.QValueBiasCallback": callback},
        {"sb3_course.callbacks.QValueBiasCallback": {**callback, "bootstrap_truncated": True}},
    ]
    return {env: entry}


def run(algo: str, seed: int, args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    conf = folder / f"{algo}.yml"
    conf.write_text(yaml.safe_dump(conf_with_callback(algo, args.env, args)))
    command = [
        sys.executable, "-m", "sb3_course", "train", "--algo", algo, "--env", args.env, "--seed", str(seed),
        "--conf-file", str(conf), "--num-threads", "1", "--verbose", "0", "-f", str(folder / f"{algo}_{seed}"),
    ]  # fmt: skip
    if args.n_timesteps is not None:
        command += ["-n", str(args.n_timesteps)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        return {"algo": algo, "seed": seed, "error": result.stderr[-2000:]}
    lines = LINE.findall(result.stdout)  # the two callbacks print in turn at each evaluation
    evaluations = [
        {"timesteps": int(cut[0]), "q_mean": float(cut[3]), "bias_cut": float(cut[1]), "bias_boot": float(boot[1])}
        for cut, boot in zip(lines[::2], lines[1::2], strict=True)
    ]
    return {"algo": algo, "seed": seed, "evaluations": evaluations}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--algos", nargs="+", default=["dqn", "qrdqn", "fqi"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--n-timesteps", type=int, default=None, help="default: each algorithm's shipped budget")
    parser.add_argument("--eval-freq", type=int, default=5000)
    parser.add_argument("--n-eval-episodes", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        jobs = [(algo, seed) for seed in args.seeds for algo in args.algos]
        results = list(pool.map(lambda job: run(job[0], job[1], args, Path(tmp)), jobs))
    for result in results:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
