"""
A fingerprint of seeded launcher runs, to check that a change of the code changed no number.

    python benchmarks/fingerprint.py OUT                      # runs the commands below into OUT, writes OUT/fingerprint.json
    python benchmarks/fingerprint.py OUT --against OLD.json   # ... and lists every entry that differs from OLD.json

Each run is a short ``python -m sb3_course train --seed 3`` of one algorithm family (REINFORCE Discrete and Box, FQI
Discrete and CEM, the three tabular methods), one thread. Recorded: a hash of every array of its ``evaluations.npz``,
of every tensor of the saved zips' ``.pth`` files, and of every field of the zips' ``data`` (without wall-clock fields
and the docstrings of pickled classes). The code under test is whatever ``python -m sb3_course`` imports: to
fingerprint another commit, ``git archive`` it into a folder and run with ``PYTHONPATH`` on that folder.
"""

import argparse
import hashlib
import io
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

# each run's `train` arguments (besides --seed 3, -f and --num-threads 1)
RUNS = {
    "reinforce_cartpole": "--algo reinforce --env CartPole-v1 -n 4000 --eval-freq 1000 --eval-episodes 3",
    "reinforce_pendulum": "--algo reinforce --env Pendulum-v1 -n 2000 --eval-freq 1000 --eval-episodes 2",
    "fqi_cartpole": "--algo fqi --env CartPole-v1 -n 3000 --eval-freq 1500 --eval-episodes 3",
    "fqi_pendulum": "--algo fqi --env Pendulum-v1 -n 1200 --eval-freq 600 --eval-episodes 1 "
    "-params train_freq:600 gradient_steps:20 n_iterations:2",
    "qlearning_frozenlake": "--algo qlearning --env FrozenLake-v1 -n 6000 --eval-freq 2000 --eval-episodes 5",
    "sarsa_cliff": "--algo sarsa --env CliffWalking-v1 -n 6000 --eval-freq 2000 --eval-episodes 2",
    "esarsa_grid": "--algo expected_sarsa --env GridWorld-v0 -n 6000 --eval-freq 2000 --eval-episodes 2",
}
# fields of a zip's data that hold wall-clock time
CLOCK_FIELDS = ("start_time", "ep_info_buffer")


def digest(value: Any) -> str:
    """:return: a short hash of an array (its bytes, dtype and shape) or of a JSON value"""
    if isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        return hashlib.sha256(array.tobytes() + f"{array.dtype}{array.shape}".encode()).hexdigest()[:16]
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]


def state_entries(prefix: str, state: Any) -> dict[str, str]:
    """:return: the hash of each tensor (and other value) of a state dict, nested ones (an optimizer's) too"""
    if isinstance(state, dict):
        return {k: v for key, value in state.items() for k, v in state_entries(f"{prefix}/{key}", value).items()}
    if isinstance(state, (list, tuple)):
        return {k: v for i, value in enumerate(state) for k, v in state_entries(f"{prefix}/{i}", value).items()}
    return {prefix: digest(state.numpy() if isinstance(state, th.Tensor) else state)}


def zip_entries(path: Path) -> dict[str, str]:
    """:return: the hash of each tensor of the zip's ``.pth`` files and of each field of its ``data``"""
    entries = {}
    with zipfile.ZipFile(path) as archive:
        for member in archive.namelist():
            if member.endswith(".pth"):
                state = th.load(io.BytesIO(archive.read(member)), map_location="cpu", weights_only=True)
                entries.update(state_entries(f"{path.name}/{member}", state))
        for key, value in json.loads(archive.read("data")).items():
            if key in CLOCK_FIELDS:
                continue
            if isinstance(value, dict) and ":serialized:" in value:
                # a pickled object: its readable fields, without the docstrings and memory addresses
                readable = {k: v for k, v in value.items() if k not in (":serialized:", "__doc__")}
                value = re.sub(r"0x[0-9a-f]+", "", json.dumps(readable, sort_keys=True))
            entries[f"{path.name}/data/{key}"] = digest(value)
    return entries


def fingerprint(out: Path) -> dict[str, dict[str, Any]]:
    """:return: per run, its exit status, evaluation means and the hashes of its files"""
    result: dict[str, dict[str, Any]] = {}
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for name, args in RUNS.items():
        folder = out / name
        command = [
            sys.executable,
            "-m",
            "sb3_course",
            "train",
            *args.split(),
            "--seed",
            "3",
            "-f",
            str(folder),
            "--num-threads",
            "1",
        ]
        proc = subprocess.run(command, env=env, capture_output=True, text=True, cwd=out, check=False)
        entry: dict[str, Any] = {"rc": proc.returncode}
        for evaluations in folder.rglob("evaluations.npz"):
            with np.load(evaluations) as data:
                entry.update({f"eval/{key}": digest(data[key]) for key in data.files})
                entry["eval/results_mean"] = [float(x) for x in data["results"].mean(axis=1)]
        for path in sorted(folder.rglob("*.zip")):
            entry.update(zip_entries(path))
        result[name] = entry
        print(name, entry["rc"], entry.get("eval/results_mean"), flush=True)
    return result


def differences(old: dict[str, dict[str, Any]], new: dict[str, dict[str, Any]]) -> list[str]:
    """:return: a line for each entry that differs (or is missing on one side)"""
    lines = []
    for run in sorted(set(old) | set(new)):
        before, after = old.get(run, {}), new.get(run, {})
        lines += [
            f"{run} {key}: {before.get(key)} != {after.get(key)}"
            for key in sorted(set(before) | set(after))
            if before.get(key) != after.get(key)
        ]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--against", type=Path, default=None, help="a fingerprint.json to compare with")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    result = fingerprint(args.out.resolve())
    (args.out / "fingerprint.json").write_text(json.dumps(result, indent=1, sort_keys=True))
    if args.against is not None:
        lines = differences(json.loads(args.against.read_text()), result)
        print(*lines, sep="\n")
        print(f"{len(lines)} differences over {sum(len(entry) for entry in result.values())} entries")
        sys.exit(1 if lines else 0)


if __name__ == "__main__":
    main()
