"""
Hyperparameter tuning through ``sb3-course train -optimize``: the zoo's Optuna search, with what several workers
sharing one study (``--storage`` journal file or database URL, ``--study-name``) and noisy single-seed scores need.

:class:`TuningExperimentManager` is the zoo's ``ExperimentManager`` with three changes:

- ``--seeds-per-trial K``: a trial's value is the mean score of K models trained with seeds derived from the trial
  number (the zoo trains one unseeded model per trial: rl-baselines3-zoo#204);
- with ``--storage``, each trial's sampler is seeded from ``--seed`` and the trial number, so that workers started
  with the same ``--seed`` do not propose the same parameters;
- with a database URL, Optuna's tables are created with retries: workers starting together on an empty database
  otherwise fail on each other's ``CREATE TABLE``;
- ``--storage`` is checked before any env is made (:func:`storage_url`): a journal file, or a database URL whose
  driver is installed; a PostgreSQL URL uses whichever of psycopg 3 and psycopg2 is installed.

See the README's "Tuning on a shared study".
"""

import contextlib
import copy
import functools
import os
import random
import time
from collections.abc import Callable, Iterator, Sequence
from difflib import get_close_matches
from types import SimpleNamespace
from typing import Any

import numpy as np
import optuna
from optuna.distributions import BaseDistribution
from optuna.samplers import BaseSampler
from optuna.storages.journal import JournalFileBackend
from optuna.study import Study
from optuna.trial import FrozenTrial, TrialState
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS

from sb3_course.launcher.errors import one_line
from sb3_course.launcher.zoo import patched

# the zoo's samplers that take a seed (its "auto" sampler is stateful and downloaded: left as the zoo makes it)
_SEEDED_SAMPLERS = ("random", "tpe")
# PostgreSQL's drivers over libpq, which read the same URLs: psycopg 3 (the `postgres` extra) first, then psycopg2
_LIBPQ_DRIVERS = ("psycopg", "psycopg2")
POSTGRES_EXTRA = "pip install 'sb3-course[postgres]'"
STORAGE_FORMS = (
    f"a journal file PATH.log or a database URL: sqlite:///PATH.db, postgresql://USER:PASSWORD@HOST:PORT/DB ({POSTGRES_EXTRA})"
)


class TuningOptionError(Exception):
    """A tuning option that does not fit the other arguments (reported by the launcher as a usage error)."""


class _TrialNumber(int):
    """A ``--trial-id`` that is true even for trial 0: the zoo loads a trial ``if ... and self.trial_id``."""

    def __bool__(self) -> bool:
        return True


def trial_seeds(seed: int, trial_number: int, n_seeds: int) -> list[int]:
    """
    The seeds of one trial's models: trial ``n`` of a study trains seeds ``seed + n * n_seeds + k``, ``k < n_seeds``,
    so that no two trials of the study share a seed.

    :param seed: the run's ``--seed``
    :param trial_number: the trial's number in the study (unique across workers)
    :param n_seeds: ``--seeds-per-trial``
    :return: the seeds, each in ``[0, 2**32)``
    """
    return [(seed + trial_number * n_seeds + k) % 2**32 for k in range(n_seeds)]


def zoo_sampler(sampler_method: str, n_startup_trials: int, seed: int) -> BaseSampler:
    """
    The sampler the zoo makes for ``--sampler``, with the given seed.

    :param sampler_method: ``--sampler`` (``"random"``, ``"tpe"``)
    :param n_startup_trials: ``--n-startup-trials``
    :param seed: the sampler's seed
    :return: the sampler
    """
    # the zoo's own table: ExperimentManager._create_sampler reads only these two attributes of the manager
    settings = SimpleNamespace(seed=seed, n_startup_trials=n_startup_trials)
    return ExperimentManager._create_sampler(settings, sampler_method)  # type: ignore[arg-type]


class TrialSeededSampler(BaseSampler):
    """
    A sampler seeded per trial: trial ``n`` is sampled by a fresh ``make_sampler(seed)`` with ``seed`` derived from
    ``(seed, n)``. Trial numbers are handed out by the storage, so workers sharing a study with the same ``--seed``
    propose different parameters, where one sampler per worker seeded alike would propose the same ones. The
    samplers keep no state besides their random generator (the history is read from the study).

    :param make_sampler: builds the sampler of one trial from its seed (picklable: the zoo pickles the study)
    :param seed: the run's seed
    """

    def __init__(self, make_sampler: Callable[[int], BaseSampler], seed: int) -> None:
        self._make_sampler = make_sampler
        self._seed = seed
        self._samplers: dict[int, BaseSampler] = {}

    def _sampler(self, trial: FrozenTrial) -> BaseSampler:
        if trial.number not in self._samplers:
            trial_seed = int(np.random.SeedSequence([self._seed, trial.number]).generate_state(1)[0])
            self._samplers[trial.number] = self._make_sampler(trial_seed)
        return self._samplers[trial.number]

    def before_trial(self, study: Study, trial: FrozenTrial) -> None:
        self._sampler(trial).before_trial(study, trial)

    def infer_relative_search_space(self, study: Study, trial: FrozenTrial) -> dict[str, BaseDistribution]:
        return self._sampler(trial).infer_relative_search_space(study, trial)

    def sample_relative(self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]) -> dict[str, Any]:
        return self._sampler(trial).sample_relative(study, trial, search_space)

    def sample_independent(
        self, study: Study, trial: FrozenTrial, param_name: str, param_distribution: BaseDistribution
    ) -> Any:
        return self._sampler(trial).sample_independent(study, trial, param_name, param_distribution)

    def after_trial(self, study: Study, trial: FrozenTrial, state: TrialState, values: Sequence[float] | None) -> None:
        sampler = self._sampler(trial)
        del self._samplers[trial.number]
        sampler.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        # optuna reseeds a sampler shared by the threads of n_jobs > 1: each trial here has its own seed already
        pass


def storage_url(storage: str) -> str:
    """
    Check ``--storage`` as the zoo reads it, a journal file when it ends in ``.log``, else a SQLAlchemy URL, before any
    env is made: the URL's database is known to SQLAlchemy and its driver is installed. A PostgreSQL URL without a
    driver (``postgresql://``, the form of Optuna's docs) or with a libpq one (``postgresql+psycopg2://``,
    ``postgresql+psycopg://``) gets the first of the one named, psycopg 3 and psycopg2 that is installed.

    :param storage: the ``--storage`` value
    :return: the storage to open (the URL with the driver chosen)
    :raises ValueError: naming the storage (its password hidden) and what is accepted or what to install
    """
    if storage.endswith(".log"):
        return storage
    from sqlalchemy.engine import URL, make_url
    from sqlalchemy.exc import ArgumentError

    try:
        url = make_url(storage)
    except ArgumentError as error:
        hint = " (a journal file's name ends in .log)" if storage.strip() else ""
        raise ValueError(f"Invalid --storage {storage!r}: expected {STORAGE_FORMS}{hint}") from error
    shown = url.render_as_string(hide_password=True)
    backend, _, driver = url.drivername.partition("+")

    def importable(candidate: URL) -> ImportError | None:
        try:
            candidate.get_dialect().import_dbapi()
        except ImportError as error:
            return error
        return None

    if backend == "postgresql" and driver in ("", *_LIBPQ_DRIVERS):
        for name in dict.fromkeys([driver or _LIBPQ_DRIVERS[0], *_LIBPQ_DRIVERS]):
            candidate = url.set(drivername=f"postgresql+{name}")
            if importable(candidate) is None:
                return storage if name == driver else candidate.render_as_string(hide_password=False)
        raise ValueError(
            f"Invalid --storage {shown!r}: no PostgreSQL driver is installed (psycopg 3 or psycopg2): {POSTGRES_EXTRA}"
        )
    try:
        url.get_dialect()
    except ArgumentError as error:  # NoSuchModuleError: not a database SQLAlchemy knows
        import sqlalchemy.dialects

        known = sqlalchemy.dialects.__all__
        close = get_close_matches(backend, known, 1)
        hint = f", did you mean {close[0]!r}?" if close else f" (SQLAlchemy's: {', '.join(known)})."
        raise ValueError(
            f"Invalid --storage {shown!r}: unknown database {backend!r}{hint} Expected {STORAGE_FORMS}"
        ) from error
    missing = importable(url)
    if missing is not None:
        raise ValueError(
            f"Invalid --storage {shown!r}: its driver {url.get_dialect().driver} is not installed "
            f"({one_line(str(missing))}): install it, or use {STORAGE_FORMS}"
        )
    return storage


def _sqlite_folder(storage: str) -> None:
    """Make the folder of a ``sqlite:///PATH`` database file, as the zoo makes a journal file's."""
    from sqlalchemy.engine import make_url

    url = make_url(storage)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:") and "uri" not in url.query:
        os.makedirs(os.path.dirname(url.database) or ".", exist_ok=True)  # type: ignore[arg-type]


@contextlib.contextmanager
def database_errors(storage: str) -> Iterator[None]:
    """A database that cannot be opened (not answering, refusing the user, no such database) as a ``ValueError``."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import OperationalError

    try:
        yield
    except OperationalError as error:
        shown = make_url(storage).render_as_string(hide_password=True)
        reason = one_line(str(error.orig or error))
        raise ValueError(f"Invalid --storage {shown!r}: cannot open the database ({reason})") from error


def create_tables(storage_url: str, attempts: int = 10) -> None:
    """
    Create Optuna's tables in an empty database, retrying while another worker creates them at the same moment:
    concurrent ``RDBStorage(url)`` on a fresh PostgreSQL database fail with ``UniqueViolation`` on
    ``pg_type_typname_nsp_index`` (``CREATE TYPE`` / ``CREATE TABLE`` race). Once the tables exist, opening the
    storage only reads them.

    :param storage_url: a SQLAlchemy URL, e.g. ``postgresql+psycopg2://user:password@host/db``
    :param attempts: how many times to try before raising the last error
    :raises ValueError: when the database cannot be opened (not answering, refusing the user, no such database)
    """
    from sqlalchemy.exc import IntegrityError, ProgrammingError

    for attempt in range(attempts):
        try:
            with database_errors(storage_url):
                storage = optuna.storages.RDBStorage(storage_url)
        except (IntegrityError, ProgrammingError):
            if attempt == attempts - 1:
                raise
            # the other worker's transaction is committing: try again after it
            time.sleep(0.1 + random.random() * 0.4)
        else:
            storage.engine.dispose()
            return


def _seeded_model(algo_class: type, model_seed: int, **kwargs: Any) -> Any:
    # the zoo's objective builds the model with seed=None
    return algo_class(**{**kwargs, "seed": model_seed})


class _NotReported:
    """
    The trial as a seed after the first sees it: suggestions and attributes go to the trial, evaluations don't.

    :param trial: the Optuna trial
    """

    def __init__(self, trial: optuna.Trial) -> None:
        self._trial = trial

    def __getattr__(self, name: str) -> Any:
        return getattr(self._trial, name)

    def report(self, value: float, step: int) -> None:
        pass

    def should_prune(self) -> bool:
        return False


class TuningExperimentManager(ExperimentManager):
    """
    The zoo's ``ExperimentManager`` for ``sb3-course train``: seeds per trial, a sampler seeded per trial for a
    shared study, database tables created with retries (see the module docstring).

    With ``seeds_per_trial=K``, trial ``n`` trains and evaluates K models one after the other, with seeds
    :func:`trial_seeds` (model and envs seeded, as ``sb3-course train --seed S`` would), stores them as the user
    attributes ``seeds`` and ``seed_scores`` (each seed's last evaluation, the zoo's score), and returns their mean.
    Only the first seed's evaluations are reported to the pruner: intermediate values stay comparable across trials
    (the zoo's one curve per trial), and a trial is pruned before its other seeds run.
    ``--optimization-log-path P`` keeps seed ``k``'s files in ``P/seed_<k>/trial_<n>``.

    :param args: the zoo's positional arguments
    :param seeds_per_trial: K (None: the zoo's objective, one unseeded model per trial)
    :param kwargs: the zoo's keyword arguments
    """

    def __init__(self, *args: Any, seeds_per_trial: int | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.storage is not None:
            self.storage = storage_url(self.storage)
        if self.optimize_hyperparameters and self.algo not in HYPERPARAMS_SAMPLER:
            raise TuningOptionError(
                f"-optimize needs a search space: --algo {self.algo} has no Optuna sampler (a plugin "
                "gives one as AlgorithmPlugin(sampler=...), see docs/plugins.md)"
            )
        if self.trial_id is not None:
            if self.storage is None or self.study_name is None:
                raise TuningOptionError("--trial-id needs --storage and --study-name: the study whose trial to train")
            if self.algo not in HYPERPARAMS_CONVERTER:
                raise TuningOptionError(
                    f"--trial-id needs --algo {self.algo}'s converter of a trial's parameters, which "
                    "it has not (a plugin gives one as AlgorithmPlugin(converter=...))"
                )
            self.trial_id = _TrialNumber(self.trial_id)
        self.seeds_per_trial = seeds_per_trial
        if seeds_per_trial is not None and not self.optimize_hyperparameters:
            raise TuningOptionError("--seeds-per-trial needs -optimize")
        if seeds_per_trial is not None and self.n_jobs > 1:
            # the seeds are set on the zoo's shared tables: one trial at a time per process
            raise TuningOptionError(
                "--seeds-per-trial runs one trial at a time: run several workers on one --storage instead of --n-jobs"
            )

    def load_trial(self, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True) -> dict[str, Any]:
        # (--trial-id): the zoo's, with a missing study or trial, or a trial of another search space, named in one line
        if trial_id is not None and trial_id < 0:
            raise ValueError(f"Invalid --trial-id {trial_id}: expected a trial number >= 0")
        if storage.endswith(".log"):
            optuna_storage: Any = optuna.storages.JournalStorage(JournalFileBackend(storage))
        else:
            optuna_storage = storage
        with database_errors(storage):
            if study_name not in optuna.get_all_study_names(optuna_storage):
                raise ValueError(f"Invalid --study-name {study_name!r}: no such study in --storage {storage!r}")
            n_trials = len(optuna.load_study(study_name=study_name, storage=optuna_storage).trials)
        if trial_id is not None and trial_id >= n_trials:
            raise ValueError(f"Invalid --trial-id {trial_id}: study {study_name!r} has trials 0 to {n_trials - 1}")
        try:
            return super().load_trial(storage, study_name, trial_id, convert)
        except KeyError as error:  # converting the trial's parameters to --algo's hyperparameters
            raise ValueError(
                f"Invalid --trial-id {trial_id}: its parameters lack {error} of --algo {self.algo}'s search "
                f"space (a study of another algorithm?)"
            ) from error

    def _create_sampler(self, sampler_method: str) -> BaseSampler:
        if self.storage is None or sampler_method not in _SEEDED_SAMPLERS:
            return super()._create_sampler(sampler_method)
        return TrialSeededSampler(functools.partial(zoo_sampler, sampler_method, self.n_startup_trials), self.seed)

    def hyperparameters_optimization(self) -> None:
        if self.storage is not None and not self.storage.endswith(".log"):
            _sqlite_folder(self.storage)
            create_tables(self.storage)
        super().hyperparameters_optimization()

    def objective(self, trial: optuna.Trial) -> float:
        if self.seeds_per_trial is None:
            return super().objective(trial)
        seeds = trial_seeds(self.seed, trial.number, self.seeds_per_trial)
        trial.set_user_attr("seeds", seeds)
        scores: list[float] = []
        for index, seed in enumerate(seeds):
            seed_trial = trial if index == 0 else _NotReported(trial)
            scores.append(self._seed_objective(seed_trial, seed, index))
            trial.set_user_attr("seed_scores", list(scores))
        return float(np.mean(scores))

    def _seed_objective(self, trial: Any, seed: int, index: int) -> float:
        """
        The zoo's objective for one seed: its envs seeded with ``seed`` (the zoo seeds them with ``self.seed``) and
        its model built with ``seed``.

        :param trial: the trial, or its unreported view for the seeds after the first
        :param seed: the seed
        :param index: the seed's index in the trial
        :return: the seed's score (its last evaluation's mean return)
        """
        one_seed = copy.copy(self)
        one_seed.seed = seed
        if self.optimization_log_path is not None:
            one_seed.optimization_log_path = os.path.join(self.optimization_log_path, f"seed_{index}")
        algo_class = ALGOS[self.algo]
        ALGOS[self.algo] = functools.partial(_seeded_model, algo_class, seed)  # type: ignore[assignment]
        try:
            return float(ExperimentManager.objective(one_seed, trial))
        finally:
            ALGOS[self.algo] = algo_class


@contextlib.contextmanager
def tuning_experiments(seeds_per_trial: int | None) -> Iterator[None]:
    """
    Make the zoo's ``train()`` build a :class:`TuningExperimentManager`.

    :param seeds_per_trial: ``--seeds-per-trial`` (None when not given)
    """
    import rl_zoo3.train

    # (train() only calls it)
    with patched(
        rl_zoo3.train, "ExperimentManager", functools.partial(TuningExperimentManager, seeds_per_trial=seeds_per_trial)
    ):
        yield
