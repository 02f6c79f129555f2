"""
Tuning through ``sb3-course train -optimize``: several workers at once on one shared study (an Optuna journal file,
then a real PostgreSQL server started for the test), and ``--seeds-per-trial``.
"""

import json
import os
import pickle
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from functools import partial
from glob import glob
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pytest
import yaml
from optuna.storages.journal import JournalFileBackend
from optuna.trial import TrialState

from sb3_course.launcher import main
from sb3_course.launcher.tuning import TrialSeededSampler, trial_seeds, zoo_sampler

STUDY = "shared"
# one worker: 2 trials of 300 steps, one evaluation of 2 episodes each; --seed 0 in every worker
WORKER = [
    "train", "--algo", "reinforce", "--env", "CartPole-v1", "-optimize", "--n-trials", "2", "-n", "300",
    "--n-evaluations", "1", "--eval-episodes", "2", "--num-threads", "1", "--seed", "0", "--no-optim-plots",
    "--study-name", STUDY,
]  # fmt: skip
POSTGRES_PROGRAMS = ("initdb", "pg_ctl", "createdb")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _run_workers(storage: str, tmp_path: Path, n_workers: int = 2, extra: tuple[str, ...] = ()) -> None:
    """Start ``n_workers`` ``sb3-course train -optimize`` on ``storage`` at once (each its own -f), wait for all."""
    workers = [
        subprocess.Popen(
            [sys.executable, "-m", "sb3_course", *WORKER, *extra, "--storage", storage, "-f", str(tmp_path / f"logs_{i}")],
            cwd=tmp_path,
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(n_workers)
    ]
    outputs = [worker.communicate(timeout=300)[0] for worker in workers]
    for worker, output in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, output


def _assert_trials_add_up(study: optuna.Study, n_trials: int) -> None:
    trials = study.get_trials()
    # none lost, none doubled: the numbers 0..n-1, every trial finished
    assert sorted(trial.number for trial in trials) == list(range(n_trials))
    assert [trial.state for trial in trials] == [TrialState.COMPLETE] * n_trials
    # every worker has --seed 0, yet each trial has its own parameters: the sampler is seeded per trial number
    assert len({json.dumps(trial.params, sort_keys=True) for trial in trials}) == n_trials


def test_two_workers_share_a_journal_file(tmp_path: Path) -> None:
    storage = str(tmp_path / "study.log")
    _run_workers(storage, tmp_path)
    backend = JournalFileBackend(storage)
    _assert_trials_add_up(optuna.load_study(study_name=STUDY, storage=optuna.storages.JournalStorage(backend)), 4)


def _postgres_programs() -> dict[str, str] | None:
    """:return: the paths of initdb, pg_ctl and createdb, from one Debian/Ubuntu install folder or PATH; None if absent"""
    # (Debian's /usr/bin/createdb is a wrapper that picks a version: the install folder's programs go together)
    for folder in [*sorted(glob("/usr/lib/postgresql/*/bin"), reverse=True), None]:
        found = {name: shutil.which(name, path=folder) for name in POSTGRES_PROGRAMS}
        if all(found.values()):
            return found  # type: ignore[return-value]
    return None


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _check(command: list[str]) -> None:
    proc = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, f"{command} failed:\n{proc.stdout}\n{proc.stderr}"


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    """A throwaway PostgreSQL server on 127.0.0.1 with an empty database, stopped and deleted afterwards."""
    programs = _postgres_programs()
    if programs is None:
        pytest.skip(f"PostgreSQL not installed ({', '.join(POSTGRES_PROGRAMS)} not on PATH nor in /usr/lib/postgresql/*/bin)")
    # PostgreSQL refuses to run as root: then the server runs as the postgres user, in a folder it owns (not under /root)
    folder = Path(tempfile.mkdtemp(prefix="sb3-course-postgres-", dir="/tmp"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        shutil.chown(folder, user="postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    data, port = folder / "data", _free_port()
    server = f"-p {port} -k {folder} -c listen_addresses=127.0.0.1 -c fsync=off"
    _check([*as_user, programs["initdb"], "-D", str(data), "-U", "postgres", "-A", "trust", "--no-sync"])
    _check([*as_user, programs["pg_ctl"], "-D", str(data), "-l", str(folder / "server.log"), "-o", server, "-w", "start"])
    try:
        _check([*as_user, programs["createdb"], "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "optuna"])
        # the form of Optuna's docs (SQLAlchemy's default driver for it is psycopg 3)
        yield f"postgresql://postgres@127.0.0.1:{port}/optuna"
    finally:
        _check([*as_user, programs["pg_ctl"], "-D", str(data), "-m", "immediate", "stop"])
        shutil.rmtree(folder, ignore_errors=True)


def test_two_workers_share_a_postgres_database(postgres_url: str, tmp_path: Path) -> None:
    # an empty database: both workers also race to create Optuna's tables
    _run_workers(postgres_url, tmp_path)
    _assert_trials_add_up(optuna.load_study(study_name=STUDY, storage=postgres_url), 4)


# one trial of 64 steps, in-process
ONE_TRIAL = [*WORKER[: WORKER.index("--n-trials")], "--n-trials", "1", "-n", "64", *WORKER[WORKER.index("--n-evaluations") :]]


def _sampled_only(self: Any, trial: optuna.Trial) -> float:
    """The zoo's objective without its training: the trial's parameters sampled, a constant value."""
    import rl_zoo3.exp_manager

    rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER[self.algo](trial, self.n_actions, self.n_envs, {})
    return 0.0


@pytest.fixture
def no_training(monkeypatch: pytest.MonkeyPatch) -> None:
    """Trials that sample their parameters and train nothing; ``train`` saves the untrained model."""
    from rl_zoo3.exp_manager import ExperimentManager

    monkeypatch.setattr(ExperimentManager, "objective", _sampled_only)
    monkeypatch.setattr(ExperimentManager, "learn", lambda self, model: None)


def _hide(monkeypatch: pytest.MonkeyPatch, modules: tuple[str, ...]) -> None:
    """Make ``import NAME`` fail for each module (a driver not installed)."""
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "scheme, hidden",
    [
        ("postgresql", ()),  # psycopg 3, the `postgres` extra
        ("postgresql+psycopg", ()),
        ("postgresql+psycopg2", ("psycopg2",)),  # the README's former spelling with only the extra installed
        ("postgresql", ("psycopg",)),  # the former extra (psycopg2 only) installed
        ("postgresql+psycopg2", ("psycopg",)),
    ],
)
def test_postgres_url_forms(
    scheme: str,
    hidden: tuple[str, ...],
    postgres_url: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
    no_training: None,
) -> None:
    """Every spelling of a PostgreSQL URL trains a trial with whichever of psycopg 3 and psycopg2 is installed."""
    _hide(monkeypatch, hidden)
    url, study_name = postgres_url.replace("postgresql://", f"{scheme}://"), f"{scheme}-{'-'.join(hidden)}"
    main([*ONE_TRIAL, "--study-name", study_name, "--storage", url, "-f", str(tmp_path / "logs")])
    capsys.readouterr()
    monkeypatch.undo()
    study = optuna.load_study(study_name=study_name, storage=postgres_url)
    assert [trial.state for trial in study.trials] == [TrialState.COMPLETE]


@pytest.mark.parametrize(
    "storage, hidden, message",
    [
        ("postgresql://u@127.0.0.1/db", ("psycopg", "psycopg2"), "pip install 'sb3-course[postgres]'"),
        ("postgresql+psycopg2://u@127.0.0.1/db", ("psycopg", "psycopg2"), "pip install 'sb3-course[postgres]'"),
        ("postgresql+pg8000://u@127.0.0.1/db", ("pg8000",), "its driver pg8000 is not installed"),
        ("mysql://u@127.0.0.1/db", ("MySQLdb",), "its driver mysqldb is not installed"),
        ("postgress://u@127.0.0.1/db", (), "unknown database 'postgress', did you mean 'postgresql'?"),
        ("sqlite3:///study.db", (), "unknown database 'sqlite3', did you mean 'sqlite'?"),
        ("study.journal", (), "a journal file's name ends in .log"),
        ("logs/study.db", (), "a journal file's name ends in .log"),
        ("", (), "expected a journal file PATH.log or a database URL"),
    ],
)
def test_bad_storage_is_one_line(
    storage: str, hidden: tuple[str, ...], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """A storage that cannot be opened as written: one line naming it and what to install or write, before any env."""
    from rl_zoo3.exp_manager import ExperimentManager

    def no_env(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("an env was made")

    monkeypatch.setattr(ExperimentManager, "create_envs", no_env)
    monkeypatch.chdir(tmp_path)
    _hide(monkeypatch, hidden)
    with pytest.raises(SystemExit) as exit_info:
        main([*ONE_TRIAL, "--storage", storage, "-f", str(tmp_path / "logs")])
    error = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(error) == 1, error
    assert error[0].startswith(f"sb3-course train: error: Invalid --storage {storage!r}: "), error
    assert message in error[0], error
    assert not (tmp_path / "logs").exists()


def test_unreachable_database_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """A database that does not answer (nothing listens on the port): one line, the password hidden."""
    monkeypatch.chdir(tmp_path)
    storage = f"postgresql://user:secret@127.0.0.1:{_free_port()}/optuna"
    with pytest.raises(SystemExit) as exit_info:
        main([*ONE_TRIAL, "--storage", storage, "-f", str(tmp_path / "logs")])
    error = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(error) == 1, error
    # (with the driver it was opened with)
    shown = r"'postgresql(\+psycopg2?)?://user:\*\*\*@127.0.0.1:\d+/optuna'"
    assert re.search(f"Invalid --storage {shown}: cannot open the database \\(", error[0]), error
    assert "secret" not in error[0]


def test_sqlite_file_in_a_new_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys, no_training: None) -> None:
    """``sqlite:///a/b/study.db``: its folder is made, as the zoo makes a journal file's."""
    monkeypatch.chdir(tmp_path)
    main([*ONE_TRIAL, "--storage", "sqlite:///new/folder/study.db", "-f", str(tmp_path / "logs")])
    capsys.readouterr()
    study = optuna.load_study(study_name=STUDY, storage=f"sqlite:///{tmp_path}/new/folder/study.db")
    assert [trial.state for trial in study.trials] == [TrialState.COMPLETE]


def test_train_a_trial(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys, no_training: None) -> None:
    """``--trial-id N`` trains with trial N's parameters, trial 0 too (the zoo skips a falsy trial id)."""
    monkeypatch.chdir(tmp_path)
    main([*ONE_TRIAL, "--storage", "study.log", "-f", "tuning"])
    storage = optuna.storages.JournalStorage(JournalFileBackend("study.log"))
    params = optuna.load_study(study_name=STUDY, storage=storage).trials[0].params
    trial = [*ONE_TRIAL[: ONE_TRIAL.index("-optimize")], "-n", "64", "--storage", "study.log", "--study-name", STUDY]
    main([*trial, "--trial-id", "0", "--eval-freq", "-1", "-f", "logs"])
    config = yaml.load((tmp_path / "logs/reinforce/CartPole-v1_1/CartPole-v1/config.yml").read_text(), yaml.UnsafeLoader)
    # (the yml entry's learning rate is the schedule 'lin_1e-2', the trial's a float)
    assert dict(config)["learning_rate"] == params["learning_rate"], (config, params)
    capsys.readouterr()
    bad_ids = [("1", "Invalid --trial-id 1: study 'shared' has trials 0 to 0"), ("-1", "expected a trial number >= 0")]
    for trial_id, message in bad_ids:
        with pytest.raises(SystemExit):
            main([*trial, "--trial-id", trial_id, "-f", "logs"])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*trial[: trial.index("--study-name")], "--study-name", "nope", "--trial-id", "0", "-f", "logs"])
    assert "Invalid --study-name 'nope': no such study in --storage 'study.log'" in capsys.readouterr().err


def test_seeds_per_trial(tmp_path: Path) -> None:
    storage = str(tmp_path / "study.log")
    _run_workers(storage, tmp_path, n_workers=1, extra=("--seeds-per-trial", "2"))
    backend = JournalFileBackend(storage)
    trials = optuna.load_study(study_name=STUDY, storage=optuna.storages.JournalStorage(backend)).get_trials()
    assert [trial.state for trial in trials] == [TrialState.COMPLETE] * 2
    for trial in trials:
        scores = trial.user_attrs["seed_scores"]
        assert trial.user_attrs["seeds"] == trial_seeds(0, trial.number, 2)
        assert len(scores) == 2
        assert trial.value == float(np.mean(scores))
        # the pruner saw the first seed's evaluations: the last one reported is the first seed's score
        assert trial.intermediate_values[max(trial.intermediate_values)] == scores[0]
    # every model of the study has its own seed
    assert sorted(seed for trial in trials for seed in trial.user_attrs["seeds"]) == [0, 1, 2, 3]

    # the seeds are the models' seeds: trial 0 with one seed has the parameters of trial 0 above (the sampler is
    # seeded by the trial number), its seed 0, and the score of its first seed
    _run_workers(storage, tmp_path, n_workers=1, extra=("--seeds-per-trial", "1", "--n-trials", "1", "--study-name", "one"))
    one_seed = optuna.load_study(study_name="one", storage=optuna.storages.JournalStorage(backend)).trials[0]
    assert one_seed.params == trials[0].params
    assert one_seed.user_attrs["seeds"] == [0]
    assert one_seed.value == trials[0].user_attrs["seed_scores"][0]


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--seeds-per-trial", "0"], "expected one integer K >= 1, got '0'"),
        (["--seeds-per-trial=two"], "expected one integer K >= 1, got 'two'"),
        (["--seeds-per-trial"], "expected one integer K >= 1"),
        (["--seeds-per-trial", "2", "--n-jobs", "2"], "instead of --n-jobs"),
        (["--seeds-per-trial", "2", "--no-optimize"], "--seeds-per-trial needs -optimize"),
    ],
)
def test_bad_seeds_per_trial(arguments: list[str], message: str, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    base = [*WORKER, "--storage", "study.log"]
    if "--no-optimize" in arguments:
        arguments = [arg for arg in arguments if arg != "--no-optimize"]
        base.remove("-optimize")
    with pytest.raises(SystemExit) as exit_info:
        main([*base, *arguments])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error[-1].startswith("sb3-course train: error: ") and message in error[-1], error
    assert not (tmp_path / "study.log").exists()


def _sample(sampler: Any, n_trials: int) -> list[dict[str, Any]]:
    study = optuna.create_study(sampler=sampler)
    study.optimize(lambda trial: trial.suggest_float("x", 0.0, 1.0) + trial.suggest_int("n", 0, 100), n_trials=n_trials)
    return [trial.params for trial in study.trials]


@pytest.mark.parametrize("method", ["random", "tpe"])
def test_trial_seeded_sampler(method: str) -> None:
    make = partial(zoo_sampler, method, 2)
    first, again = _sample(TrialSeededSampler(make, seed=0), 4), _sample(TrialSeededSampler(make, seed=0), 4)
    # trial n is sampled with a seed of (seed, n): the same in every run, different from trial to trial
    assert first == again
    assert len({json.dumps(params, sort_keys=True) for params in first}) == 4
    assert _sample(TrialSeededSampler(make, seed=1), 4) != first
    # the zoo pickles the study, its sampler included
    pickle.loads(pickle.dumps(TrialSeededSampler(make, seed=0)))
