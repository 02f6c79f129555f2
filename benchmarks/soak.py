"""
Soak test: resident memory of long runs of REINFORCE and FQI on CartPole-v1, which must stay flat after warm-up.

    OMP_NUM_THREADS=1 python benchmarks/soak.py --reinforce-steps 1000000 --fqi-steps 200000 --seed 0

Each algorithm runs in its own fresh Python process (so one run's memory does not count in the other's) with its
shipped CartPole-v1 hyperparameters (``hyperparams/reinforce.yml`` and ``hyperparams/fqi.yml``, through
:func:`sb3_course.launcher.zoo.shipped_conf_file`; ``n_timesteps`` replaced by the step budget), one torch thread, ``cpu``.
A callback reads the process' ``VmRSS`` (resident now) and ``VmHWM`` (peak resident so far, kept by the kernel: it
also catches peaks between two samples, e.g. inside FQI's training rounds) from ``/proc/self/status`` (psutil is
not a dependency) every ``--sample-every`` env steps, and prints a row at every ``1 / --rows`` of the run.

The verdict compares the end with the end of warm-up (``--warm-up``, a fraction of the run): the peak (VmHWM) at the
end minus the peak at warm-up; the run is "flat after warm-up" when that growth is within ``--tolerance`` of the peak
at warm-up (a leak raises the peak, unlike the swings of VmRSS between batches of different sizes, which the table
shows too: the sampled VmRSS after warm-up, its range and its end minus its value at warm-up).
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch as th
import yaml
from rl_zoo3.utils import linear_schedule
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_course import FQI, REINFORCE
from sb3_course.launcher.zoo import shipped_conf_file

ENV_ID = "CartPole-v1"
ALGOS = {"reinforce": REINFORCE, "fqi": FQI}
MIB = 1024 * 1024


def memory() -> tuple[int, int]:
    """:return: (VmRSS, VmHWM) of this process, in bytes"""
    values = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            values[key] = int(value.split()[0]) * 1024  # kB
    return values["VmRSS"], values["VmHWM"]


def shipped_hyperparameters(algo: str) -> dict[str, Any]:
    """The CartPole-v1 entry of the shipped yml, as constructor kwargs (plus ``n_envs``, 1 when absent)."""
    hyperparams = dict(yaml.safe_load(Path(shipped_conf_file(algo)).read_text())[ENV_ID])
    del hyperparams["n_timesteps"], hyperparams["policy"]
    hyperparams.setdefault("n_envs", 1)
    if isinstance(hyperparams.get("learning_rate"), str):
        hyperparams["learning_rate"] = linear_schedule(hyperparams["learning_rate"].removeprefix("lin_"))
    hyperparams["policy_kwargs"] = eval(hyperparams.get("policy_kwargs", "dict()"))
    return hyperparams


class MemorySampler(BaseCallback):
    """
    Reads VmRSS / VmHWM every ``sample_every`` env steps; keeps one row every ``row_every`` steps.

    :param sample_every: env steps between two reads of ``/proc/self/status``
    :param row_every: env steps between two rows of the table
    """

    def __init__(self, sample_every: int, row_every: int):
        super().__init__()
        self.sample_every = sample_every
        self.row_every = row_every
        # (num_timesteps, VmRSS, VmHWM) of every sample
        self.samples: list[tuple[int, int, int]] = []
        self.rows: list[dict[str, Any]] = []
        self._next_sample = 0
        self._next_row = 0
        self._start = time.perf_counter()

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()
        self._sample()

    def _sample(self) -> None:
        rss, hwm = memory()
        self.samples.append((self.num_timesteps, rss, hwm))
        self._next_sample = self.num_timesteps + self.sample_every
        if self.num_timesteps >= self._next_row:
            row = dict(steps=self.num_timesteps, seconds=round(time.perf_counter() - self._start, 1),
                       rss_mib=round(rss / MIB, 1), hwm_mib=round(hwm / MIB, 1))  # fmt: skip
            self.rows.append(row)
            print(json.dumps(row), flush=True)
            self._next_row += self.row_every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_sample:
            self._sample()
        return True

    def _on_training_end(self) -> None:
        self._next_row = self.num_timesteps  # the last row, whatever the step
        self._sample()


def soak(algo: str, timesteps: int, seed: int, sample_every: int, rows: int, warm_up: float, tolerance: float) -> dict:
    """One run of ``algo`` in this process. :return: its table and verdict"""
    th.set_num_threads(1)
    hyperparams = shipped_hyperparameters(algo)
    env = make_vec_env(ENV_ID, n_envs=hyperparams.pop("n_envs"), seed=seed)
    model = ALGOS[algo]("MlpPolicy", env, seed=seed, device="cpu", **hyperparams)
    sampler = MemorySampler(sample_every, max(timesteps // rows, 1))
    start = time.perf_counter()
    model.learn(timesteps, callback=sampler)
    seconds = time.perf_counter() - start

    warm_up_step = warm_up * model.num_timesteps
    after = [sample for sample in sampler.samples if sample[0] >= warm_up_step]
    _, rss_warm, hwm_warm = after[0]
    _, rss_end, hwm_end = sampler.samples[-1]
    peak_growth = hwm_end - hwm_warm
    flat = peak_growth <= tolerance * hwm_warm

    def mib(n_bytes: float) -> float:
        return round(n_bytes / MIB, 2)

    return dict(
        algo=algo,
        num_timesteps=model.num_timesteps,
        seconds=round(seconds, 1),
        n_samples=len(sampler.samples),
        warm_up_step=after[0][0],
        peak_at_warm_up_mib=mib(hwm_warm),
        peak_at_end_mib=mib(hwm_end),
        peak_growth_mib=mib(peak_growth),
        peak_growth_percent=round(100 * peak_growth / hwm_warm, 2),
        rss_after_warm_up_min_mib=mib(min(rss for _, rss, _ in after)),
        rss_after_warm_up_max_mib=mib(max(rss for _, rss, _ in after)),
        rss_end_minus_warm_up_mib=mib(rss_end - rss_warm),
        verdict="flat after warm-up" if flat else f"GROWS after warm-up (peak up more than {tolerance:.0%})",
        table=sampler.rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reinforce-steps", type=int, default=1_000_000)
    parser.add_argument("--fqi-steps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sample-every", type=int, default=1000, help="env steps between two memory reads")
    parser.add_argument("--rows", type=int, default=20, help="rows of the table per run")
    parser.add_argument("--warm-up", type=float, default=0.2, help="fraction of the run counted as warm-up")
    parser.add_argument("--tolerance", type=float, default=0.05, help="growth allowed after warm-up, fraction of RSS")
    parser.add_argument("--only", choices=sorted(ALGOS), help="run this algorithm here (the parent runs one per process)")
    args = parser.parse_args()
    options = [f"--seed={args.seed}", f"--sample-every={args.sample_every}", f"--rows={args.rows}",
               f"--warm-up={args.warm_up}", f"--tolerance={args.tolerance}"]  # fmt: skip
    if args.only is not None:
        timesteps = args.reinforce_steps if args.only == "reinforce" else args.fqi_steps
        result = soak(args.only, timesteps, args.seed, args.sample_every, args.rows, args.warm_up, args.tolerance)
        print("RESULT", json.dumps(result), flush=True)
        return
    results = []
    for algo, steps in (("reinforce", args.reinforce_steps), ("fqi", args.fqi_steps)):
        print(f"== {algo}, {steps} steps, seed {args.seed}", flush=True)
        command = [sys.executable, __file__, f"--only={algo}", f"--{algo}-steps={steps}", *options]
        with subprocess.Popen(command, stdout=subprocess.PIPE, text=True) as proc:
            assert proc.stdout is not None
            for line in proc.stdout:
                if line.startswith("RESULT "):
                    results.append(json.loads(line.removeprefix("RESULT ")))
                else:
                    print(line, end="", flush=True)
        if proc.returncode != 0:
            raise SystemExit(f"the {algo} run failed (exit code {proc.returncode})")
    print("\n| algo | steps | seconds | peak at warm-up | peak at end | peak growth | VmRSS after warm-up (min-max) "
          "| VmRSS end - warm-up | verdict |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['algo']} | {r['num_timesteps']} | {r['seconds']} | {r['peak_at_warm_up_mib']} MiB "
              f"| {r['peak_at_end_mib']} MiB | {r['peak_growth_mib']} MiB ({r['peak_growth_percent']}%) "
              f"| {r['rss_after_warm_up_min_mib']}-{r['rss_after_warm_up_max_mib']} MiB "
              f"| {r['rss_end_minus_warm_up_mib']} MiB | {r['verdict']} |")  # fmt: skip


if __name__ == "__main__":
    main()
