"""
The README's examples run, so that a pasted example cannot rot. Sybil finds the fenced blocks; each runs in its own
temporary folder (and ``MINARI_DATASETS_PATH``): a ``python`` block in a fresh namespace, in this process; a ``bash``
block command by command, each with ``bash -c`` and the launcher of this environment first on ``PATH``, a command
ending in ``&`` in the background (waited for at the end of the block), ``# Ctrl-C`` sent SIGINT once it trains, and a
``$ command`` followed by output checked against that output (``...`` matches anything); a ``yaml`` block is parsed.

The README shows real budgets; the test needs the code path, not the learning, so budgets shrink here
(:func:`shrink_python`, :func:`shrink_command`), never in the README. What a block needs and does not make itself (a
model, a dataset) is made by its entry in ``ADAPTATIONS``; the commands that cannot run in a test are in ``SKIPPED``
(and ``ADAPTATIONS``' ``skip``), each with its reason.
"""

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium import spaces
from helpers.launcher import sigint_by_default
from sybil import Example, Sybil
from sybil.parsers.markdown import CodeBlockParser

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"


# ----------------------------------------------------------------------------------------------------------------------
# What each block needs: setups made here, literal replacements, skips


class WideBox(gym.ObservationWrapper):
    """CartPole-v1 with 1001 more observations of distinct bounds, which numpy summarises in the space's ``repr``."""

    def __init__(self) -> None:
        super().__init__(gym.make("CartPole-v1"))
        wide = np.arange(1, 1002, dtype=np.float32)
        self.observation_space = spaces.Box(-wide, wide)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.zeros(1001, dtype=np.float32)


def _record_dataset(dataset_id: str, steps: int = 300) -> None:
    """A small Minari dataset of CartPole-v1 transitions (stock DQN's first, random, steps)."""
    from stable_baselines3 import DQN

    from sb3_course.callbacks import DatasetRecorderCallback

    DQN("MlpPolicy", "CartPole-v1", learning_starts=steps, seed=0).learn(steps, callback=DatasetRecorderCallback(dataset_id))


def _save_ppo(*paths: str) -> None:
    """A PPO model of CartPole-v1, trained one short rollout, saved at each of ``paths``."""
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64, n_epochs=1, seed=0).learn(64)
    for path in paths:
        model.save(path)


def _setup_resume(namespace: dict[str, Any]) -> None:
    """The model and env that the resume snippet continues: a small FQI on a VecEnv of CartPole-v1."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_course import FQI

    namespace["env"] = env = make_vec_env("CartPole-v1", n_envs=1, seed=0)
    namespace["FQI"] = FQI
    namespace["model"] = FQI("MlpPolicy", env, train_freq=100, n_iterations=2, gradient_steps=5, seed=0)


def _setup_fqe(namespace: dict[str, Any]) -> None:
    """The PPO model and the dataset that FQE evaluates it on, and a few (s, a) to ask ``q_values`` about."""
    _save_ppo("logs/ppo/CartPole-v1_1/best_model.zip")
    _record_dataset("cartpole/dqn-v0")
    namespace["observations"] = np.zeros((3, 4), dtype=np.float32)
    namespace["actions"] = np.array([0, 1, 0])


def _setup_safe_load(namespace: dict[str, Any]) -> None:
    """The three zips that the example reads: a PPO, a Q-table, a model whose observation bounds numpy summarises."""
    from stable_baselines3 import PPO

    from sb3_course import QLearning

    _save_ppo("ppo-CartPole-v1.zip")
    QLearning("TabularPolicy", "FrozenLake-v1", seed=0).save("table.zip")
    namespace["env"] = env = WideBox()
    PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0).save("wide-box.zip")


def _setup_evaluate_offline(namespace: dict[str, Any]) -> None:
    """Two checkpoints of a PPO run (as ``train --save-freq`` names them) and the dataset they are evaluated on."""
    _save_ppo(*(f"logs/ppo/CartPole-v1_1/rl_model_{steps}_steps.zip" for steps in (64, 128)))
    _record_dataset("cartpole/dqn-v0")


@dataclass(frozen=True)
class Adaptation:
    """
    What one README block needs to run in a test.

    :param key: a line of the block (it names the block: exactly one block holds it)
    :param skip: why the block cannot run in a test (then it is skipped)
    :param setup: makes, in the block's folder, what the block reads and does not make itself; for a ``python`` block
        it also fills the namespace with what the block uses from the README's text before it
    :param replace: literal replacements in the block's text (``{repo}`` is the repository's root)
    :param expect: per command (a substring of it), the exit status it must end with and a substring of its output
    """

    key: str
    skip: str = ""
    setup: Callable[[dict[str, Any]], None] | None = None
    replace: tuple[tuple[str, str], ...] = ()
    expect: dict[str, tuple[int, str]] = field(default_factory=dict)


ADAPTATIONS = [
    Adaptation("make train", skip="`make train` creates .venv and trains for minutes; `make test` is this suite itself"),
    Adaptation("make fuzz", skip="the Makefile's targets run this suite (and its lint and type steps) themselves"),
    Adaptation("ray start --head", skip="starts Ray daemons on several machines (tests/test_compare.py runs --executor ray)"),
    Adaptation("model.save_replay_buffer", setup=_setup_resume),
    # FQE's default K=500 iterations of S=50 steps take a minute
    Adaptation('fqe = FQE("logs/ppo', setup=_setup_fqe, replace=(("seed=0)", "seed=0, n_iterations=3, gradient_steps=3)"),)),
    Adaptation('model = safe_load("ppo-CartPole-v1.zip")', setup=_setup_safe_load),
    Adaptation("sb3-course evaluate-offline --algo ppo", setup=_setup_evaluate_offline),
    # the `atari` entry collects N=10k transitions (40k emulator frames) before it looks at -n
    Adaptation(
        "sb3-course train --algo fqi --env PongNoFrameskip-v4",
        replace=(("--algo fqi --env PongNoFrameskip-v4", "--algo fqi --env PongNoFrameskip-v4 -params train_freq:250"),),
    ),
    # `...` stands for the first command's arguments: its runs are reused, and at a test's budget they fall below the
    # reference's CI (exit status 1)
    Adaptation(
        "sb3-course compare --from-logs logs",
        replace=(
            (
                "compare ... --check cartpole_pg",
                "compare --envs CartPole-v1 Acrobot-v1 --algos reinforce a2c ppo --seeds 10 "
                "-n 50000 --eval-freq 5000 --eval-episodes 10 --jobs 2 --out logs/compare --check cartpole_pg",
            ),
        ),
        expect={"--check": (1, "below the reference's 95% CI")},
    ),
]

# commands that cannot run in a test, by a pattern of their text
SKIPPED = {
    r"^createdb |postgresql://USER": "needs a PostgreSQL server (DB_HOST, USER and PASSWORD stand for yours)",
}


# ----------------------------------------------------------------------------------------------------------------------
# Budgets


def _capped(pattern: str, cap: int) -> Callable[[str], str]:
    """:return: a function that caps the number of ``pattern``'s group ``n`` at ``cap``"""

    def shrink(text: str) -> str:
        def at_most(match: re.Match[str]) -> str:
            value = int(float(match["n"].replace("_", "")))
            start, end = match.span("n")
            return f"{text[match.start() : start]}{min(value, cap)}{text[end : match.end()]}"

        return re.sub(pattern, at_most, text)

    return shrink


PYTHON_BUDGETS = [
    _capped(r"\.learn\(\s*(?P<n>[\d_]+)", 500),
    _capped(r"\beval_freq=(?P<n>\d+)", 250),
    _capped(r"\bn_eval_episodes=(?P<n>\d+)", 2),
    _capped(r"\bbuffer_size=(?P<n>[\d_]+)", 1000),
]

SHELL_BUDGETS = [
    *(
        _capped(rf"(?<!\S){flag} (?P<n>[\d.e]+)", cap)
        for flag, cap in [
            ("-n", 500),
            ("--n-steps", 500),
            ("--n-trials", 2),
            ("--seeds", 1),
            ("--seeds-per-trial", 2),
            ("--eval-freq", 250),
            ("--eval-episodes", 2),
            ("--n-iterations", 5),
            ("--gradient-steps", 5),
        ]
    ),
    lambda text: re.sub(r"--seed-list(?: \d+)+", "--seed-list 0", text),
    lambda text: re.sub(r"(compare .*--envs \S+)(?: [^-\s]\S*)+", r"\1", text),  # compare: runs on the first env only
    _capped(r"^sb3-course record-video .*(?<!\S)-n (?P<n>\d+)", 100),  # the frames of the video, encoded
]


def shrink_python(source: str) -> str:
    """The README's Python with the budgets of a test: ``learn(N)`` at most 500 steps, evaluations every 250 at most."""
    for shrink in PYTHON_BUDGETS:
        source = shrink(source)
    return source


def shrink_command(command: str, n_steps: int = 500) -> str:
    """
    A README command with the budgets of a test: ``-n`` at most 500 (and ``train`` without ``-n`` gets ``n_steps``), a
    few trials, one seed, evaluations every 250 steps of 2 episodes, compare on its first env; the ``[--optional
    arguments]`` are passed.
    """
    command = re.sub(r"\[(--[^\]]*)\]", r"\1", command)
    for shrink in SHELL_BUDGETS:
        command = shrink(command)
    trains = re.match(r"sb3-course (train|compare)\b", command) and "--from-logs" not in command
    if trains and not re.search(r"(?<!\S)-n ", command) and "--resume" not in command:  # resumed: the steps left
        command += f" -n {n_steps}"
    if trains and "-optimize" not in command and "--eval-freq" not in command:
        command += " --eval-freq 250 --eval-episodes 2"  # the plots and reports read the evaluations of every run
    if command.startswith("sb3-course compare") and "--bootstrap-reps" not in command:
        command += " --bootstrap-reps 100"  # the CIs of the report: 2000 replications take 12 s a report
    return command


# ----------------------------------------------------------------------------------------------------------------------
# The evaluators


def _adaptation(example: Example) -> Adaptation:
    matches = [a for a in ADAPTATIONS if a.key in example.parsed]
    assert len(matches) <= 1, f"README.md line {example.line}: several adaptations match"
    return matches[0] if matches else Adaptation(key="")


def _text(example: Example) -> str:
    text = str(example.parsed)
    for old, new in _adaptation(example).replace:
        assert old in text, f"README.md line {example.line}: {old!r} is not in the block any more"
        text = text.replace(old, new.format(repo=REPO))
    return text


def python_source(example: Example) -> str:
    """:return: the block's Python, shrunk, padded so that its line numbers are the README's"""
    return "\n" * (example.line + example.parsed.line_offset) + shrink_python(_text(example))


def run_python(example: Example) -> None:
    """Run a ``python`` block in a fresh namespace (its setup's names only), in the current folder."""
    namespace: dict[str, Any] = {"__name__": "readme"}
    setup = _adaptation(example).setup
    if setup is not None:
        setup(namespace)
    exec(compile(python_source(example), example.path, "exec"), namespace)


def check_yaml(example: Example) -> None:
    """A ``yaml`` block must parse (the zoo's files are plain YAML)."""
    yaml.safe_load(str(example.parsed))


@dataclass
class Command:
    """One shell command of a block, continuation lines joined, its comment dropped."""

    text: str
    line: int
    background: bool = False
    interrupt: bool = False
    output: list[str] = field(default_factory=list)  # a `$ ` command: the output the README shows after it


def commands(text: str, first_line: int) -> list[Command]:
    """
    Split a block into its commands.

    :param text: the block's text
    :param first_line: the README line of its first line
    """
    found: list[Command] = []
    prompted = any(line.startswith("$ ") for line in text.splitlines())
    pending, start = "", first_line
    for number, line in enumerate(text.splitlines(), first_line):
        if prompted and not line.startswith("$ "):
            if found and line.strip():
                found[-1].output.append(line)
            continue
        line = line.removeprefix("$ ")
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        start = start if pending else number
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        command, _, comment = (pending + line).partition(" #")
        pending = ""
        command = " ".join(command.split())
        background = command.endswith("&")
        found.append(Command(command.removesuffix("&").strip(), start, background, "Ctrl-C" in comment))
    return found


def _environ(folder: Path) -> dict[str, str]:
    """The environment of the commands: this venv's launcher first, headless, one thread, datasets in ``folder``."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        MPLBACKEND="Agg",
        MINARI_DATASETS_PATH=str(folder / "minari"),
    )
    return env


def _interrupted(command: str, folder: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """Run ``command``, Ctrl-C (SIGINT to its process group) once its first training episode is in a monitor file."""
    log = folder / "interrupted.out"
    with open(log, "w") as out:
        process = subprocess.Popen(
            ["bash", "-c", command],
            cwd=folder,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=sigint_by_default,  # a Ctrl-C must reach it, though a `make test &` ignores SIGINT
        )
    deadline = time.monotonic() + 120
    while process.poll() is None and time.monotonic() < deadline:
        if any(len(path.read_text().splitlines()) > 2 for path in folder.rglob("*.monitor.csv")):
            os.killpg(process.pid, signal.SIGINT)
            break
        time.sleep(0.1)
    process.wait(timeout=120)
    return subprocess.CompletedProcess(command, process.returncode, log.read_text())


def run_shell(example: Example) -> None:
    """Run a ``bash`` block command by command in the current folder; each must succeed (or end as ``expect`` says)."""
    adaptation, folder = _adaptation(example), Path.cwd()
    env = _environ(folder)
    if adaptation.setup is not None:
        adaptation.setup({})
    background: list[tuple[Command, subprocess.Popen[bytes]]] = []
    ran, skipped = 0, []
    for command in commands(_text(example), example.line + 1):
        reasons = [reason for pattern, reason in SKIPPED.items() if re.search(pattern, command.text)]
        if reasons:
            skipped += reasons
            continue
        ran += 1
        # shown with its output: as it is; to be interrupted: a budget long enough that it still trains when Ctrl-C
        # comes (its first episode done), on a loaded machine too (500 steps could end in between)
        text = command.text if command.output else shrink_command(command.text, 5000 if command.interrupt else 500)
        where = f"README.md line {command.line}: {text}"
        if command.background:
            # its output to a file: a pipe read only at the end would fill and stall it (and its shared study)
            with open(folder / f"line{command.line}.out", "w") as out:
                process = subprocess.Popen(["bash", "-c", text], cwd=folder, env=env, stdout=out, stderr=subprocess.STDOUT)
            background.append((command, process))
            continue
        if command.interrupt:
            result = _interrupted(text, folder, env)
        else:
            result = subprocess.run(
                ["bash", "-c", text],
                cwd=folder,
                env=env,
                text=True,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                timeout=300,
            )
        expected = next((v for k, v in adaptation.expect.items() if k in command.text), None)
        if command.output:
            # the README shows what the command prints: the error line of the launcher (exit status 2)
            pattern = ".*".join(re.escape(part) for part in "\n".join(command.output).split("..."))
            assert re.search(pattern, result.stdout), f"{where}\nprinted:\n{result.stdout}"
            expected = (2, "") if ": error:" in command.output[0] else (0, "")
        status, tail = expected or (0, "")
        assert result.returncode == status and tail in result.stdout, (
            f"{where}\nexit {result.returncode}:\n{result.stdout[-3000:]}"
        )
    for command, process in background:
        process.wait(timeout=300)
        output = (folder / f"line{command.line}.out").read_text()
        assert process.returncode == 0, f"README.md line {command.line} (&): exit {process.returncode}:\n{output[-3000:]}"
    if not ran:
        pytest.skip("; ".join(dict.fromkeys(skipped)))


SYBIL = Sybil(
    parsers=[
        CodeBlockParser("python", run_python),
        CodeBlockParser("bash", run_shell),
        CodeBlockParser("yaml", check_yaml),
    ]
)
EXAMPLES = list(SYBIL.parse(README))


def _language(example: Example) -> str:
    return str(example.region.lexemes["arguments"])


def readme_python(key: str) -> str:
    """:return: the shrunk source of the README's ``python`` block that holds ``key`` (for tests/test_release.py)"""
    (example,) = (e for e in EXAMPLES if _language(e) == "python" and key in e.parsed)
    return shrink_python(_text(example))


def test_every_adaptation_names_one_block() -> None:
    """An entry of ``ADAPTATIONS`` whose block left the README (or is now two) would silently stop applying."""
    for adaptation in ADAPTATIONS:
        holders = [e.line for e in EXAMPLES if adaptation.key in e.parsed]
        assert len(holders) == 1, f"{adaptation.key!r} is in the README blocks of lines {holders}"


def test_budgets_shrink() -> None:
    """The rewrites the README's commands go through: budgets capped, small ones kept, options passed."""
    assert shrink_command("sb3-course train --algo fqi --env CartPole-v1 -n 50000") == (
        "sb3-course train --algo fqi --env CartPole-v1 -n 500 --eval-freq 250 --eval-episodes 2"
    )
    assert shrink_command("sb3-course train --algo qlearning --env CliffWalking-v1 -n 200 --eval-freq 100") == (
        "sb3-course train --algo qlearning --env CliffWalking-v1 -n 200 --eval-freq 100"
    )
    assert shrink_command("sb3-course train --algo a2c -i m.zip --resume") == (
        "sb3-course train --algo a2c -i m.zip --resume --eval-freq 250 --eval-episodes 2"
    )
    assert shrink_command("sb3-course train --algo a2c -optimize --n-trials 20") == (
        "sb3-course train --algo a2c -optimize --n-trials 2 -n 500"
    )
    assert shrink_command("sb3-course compare --seed-list 0 1 2 --seeds 10 x [--epsilon 0.1]") == (
        "sb3-course compare --seed-list 0 --seeds 1 x --epsilon 0.1 -n 500 --eval-freq 250 --eval-episodes 2"
        " --bootstrap-reps 100"
    )
    assert shrink_command("sb3-course compare --envs CartPole-v1 Acrobot-v1 --algos a b --from-logs x") == (
        "sb3-course compare --envs CartPole-v1 --algos a b --from-logs x --bootstrap-reps 100"
    )
    assert shrink_command("sb3-course compare --from-logs logs") == "sb3-course compare --from-logs logs --bootstrap-reps 100"
    assert shrink_command("sb3-course record-video --env CartPole-v1 -n 1000") == (
        "sb3-course record-video --env CartPole-v1 -n 100"
    )
    assert shrink_python("model.learn(50_000)\nx.learn(100)\nC(eval_freq=5000)") == (
        "model.learn(500)\nx.learn(100)\nC(eval_freq=250)"
    )
    (cmd,) = commands("$ sb3-course train -x  # c\nsb3-course train: error: y ...\n", 10)
    assert (cmd.text, cmd.line, cmd.output) == ("sb3-course train -x", 10, ["sb3-course train: error: y ..."])
    first, second = commands("a \\\n    b &  # x\n\n# note\nc  # Ctrl-C at any time\n", 1)
    assert (first.text, first.line, first.background, second.text, second.line, second.interrupt) == (
        "a b",
        1,
        True,
        "c",
        5,
        True,
    )


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda e: f"line{e.line}-{_language(e)}")
def test_readme_example(example: Example, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each example of the README runs as the README says, with a test's budget, in a folder of its own."""
    skip = _adaptation(example).skip
    if skip:
        pytest.skip(skip)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    example.evaluate()
