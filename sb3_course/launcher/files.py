"""
What the launcher checks of the files it is given before it opens them: model zips (``train -i``, ``enjoy``,
``record-video``, ``collect --model``: whether ``--algo``'s algorithm saved them), Minari dataset ids, and how the zoo's
enjoy / record_video load a log folder: the zip with :func:`~sb3_course.common.safe_load.safe_load` and the files
beside it without running what they hold, unless ``--trust-pickle``. Each check raises a ``ValueError``.
"""

import warnings
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path
from typing import Any

import yaml

from sb3_course.launcher import registry
from sb3_course.launcher.zoo import patched


def model_file(path: str | Path, option: str) -> Path:
    """
    :param path: a model zip, ``.zip`` may be left out (as SB3's ``load`` allows)
    :param option: the option that gave it, for the message
    :return: the path of the file
    :raises ValueError: when there is no such file
    """
    path = Path(path)
    if not path.is_file() and Path(f"{path}.zip").is_file():
        path = Path(f"{path}.zip")
    if not path.is_file():
        raise ValueError(f"Invalid {option} {str(path)!r}: no such file")
    return path


def check_saved_by(path: str | Path, algo: str, algo_class: type) -> None:
    """
    Check that a model zip was saved by ``--algo``'s algorithm, from its plain-JSON fields (nothing un-pickled).

    :param path: the zip (an absent file or an unknown policy class is left to the loader)
    :param algo: the ``--algo`` name
    :param algo_class: its class
    :raises ValueError: naming both algorithms when the zip's policy is another algorithm's
    """
    from rl_zoo3.utils import ALGOS

    from sb3_course.common.safe_load import UnsafeFileError, policy_classes, read_data, saved_class

    if not Path(path).is_file():
        return
    entry = read_data(path).get("policy_class")
    savers = []
    for name, cls in {**ALGOS, algo: algo_class}.items():
        with suppress(UnsafeFileError):
            saved_class(Path(path), "policy_class", entry, policy_classes(cls))
            savers.append(name)
    if savers and algo not in savers:
        by = " or ".join(f"{ALGOS[name].__name__} (--algo {name})" for name in savers)
        raise ValueError(f"{str(path)!r} was saved by {by}, not by {algo_class.__name__} (--algo {algo})")


def check_trained_agent(algo: str | None, trained_agent: str | None) -> None:
    """The zoo's ``train -i/--trained-agent`` check, naming the file: a ``.zip`` that exists, of ``--algo``."""
    from rl_zoo3.utils import ALGOS

    if not trained_agent:
        return
    if not trained_agent.endswith(".zip") or not Path(trained_agent).is_file():
        raise ValueError(
            f"Invalid -i/--trained-agent {trained_agent!r}: expected an existing .zip file "
            f"({'no such file' if trained_agent.endswith('.zip') else 'not a .zip'})"
        )
    if algo in ALGOS:
        check_saved_by(trained_agent, algo, ALGOS[algo])


def check_dataset_id(dataset_id: str, option: str = "--dataset-id") -> None:
    """:raises ValueError: unless ``dataset_id`` is a Minari id with its version, ``(namespace/)name-vN``"""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(dataset_id)
    if match is None or match.group("version") is None:
        # (Minari's own parse_dataset_id fails on a missing version with a TypeError)
        why = "its version -vN is missing" if match is not None else "not of that form (a namespace has 2+ characters)"
        raise ValueError(
            f"Invalid {option} {dataset_id!r}: expected a Minari dataset id (namespace/)name-vN, e.g. cartpole/dqn-v0; {why}"
        )


@contextmanager
def checked_loading(algo: str | None, argv: list[str]) -> Iterator[list[str]]:
    """
    Load the zip of the zoo's enjoy / record_video checked: saved by ``--algo``'s algorithm, with
    ``sb3_course.safe_load`` unless our ``--trust-pickle`` is given (removed from the zoo's arguments, which this
    gives), and for the off-policy algorithms of the plugins (ours: FQI) with ``buffer_size=1``, as the zoo does for
    its own hard-coded ``off_policy_algos``. Unless ``--trust-pickle``, the files beside the zip are read without
    running what they hold (:mod:`sb3_course.common.safe_files`): ``config.yml`` / ``args.yml`` with a loader of what
    the zoo writes there (the zoo reads them with ``yaml.UnsafeLoader``), ``vecnormalize.pkl`` with a restricted
    unpickler.

    :param algo: the ``--algo``
    :param argv: the zoo enjoy / record_video arguments
    """
    import rl_zoo3.enjoy
    import rl_zoo3.utils
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_course.common import safe_files
    from sb3_course.common.safe_load import UnsafeFileError, safe_load

    zoo_argv = [arg for arg in argv if arg != "--trust-pickle"]
    trust = zoo_argv != argv
    algo_class: Any = ALGOS.get(str(algo))
    small_buffer = {"buffer_size": 1} if algo is not None and registry.off_policy(algo) else {}

    class _CheckedLoad(algo_class or object):  # type: ignore[misc]
        @classmethod
        def load(cls, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None, **kwargs: Any) -> Any:
            check_saved_by(path, str(algo), algo_class)
            kwargs = {**small_buffer, **kwargs}
            if trust:
                return algo_class.load(path, env, device, custom_objects, **kwargs)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".* only as a pickle")  # train_freq...: it only acts
                return safe_load(path, env, device, algo_class, custom_objects, **kwargs)

    with ExitStack() as stack:
        if not trust:
            # args.yml is read inline (``yaml.load(f, Loader=yaml.UnsafeLoader)``), config.yml by get_saved_hyperparams
            stack.enter_context(patched(yaml, "UnsafeLoader", safe_files.ZooYamlLoader))
            for module in (rl_zoo3.utils, rl_zoo3.enjoy):
                stack.enter_context(patched(module, "get_saved_hyperparams", safe_files.saved_hyperparams))
            stack.enter_context(patched(VecNormalize, "load", staticmethod(safe_files.load_vec_normalize)))
        if algo_class is not None:
            ALGOS[str(algo)] = _CheckedLoad
            stack.callback(ALGOS.__setitem__, str(algo), algo_class)
        try:
            yield zoo_argv
        except UnsafeFileError as error:
            raise UnsafeFileError(f"{error} (--trust-pickle to read it as the zoo does, running what it holds)") from error
