"""
The defects issue 19's matrix found in ``collect``, ``all-plots`` and ``plot-from-file``, each with a test that failed
before its fix: a tabular model's 0-d action, image observations JPEG-encoded, one run evaluated with one episode, one
seed; and a property over the shapes of the evaluations ``all-plots`` reads (runs x evaluations x episodes).
"""

import contextlib
import io
import os
import pickle
import re
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari
import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import TABULAR
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from matplotlib import pyplot as plt

from sb3_course.launcher import main
from sb3_course.offline.collect import collect_dataset
from sb3_course.tabular.td import TabularAlgorithm

PNG = b"\x89PNG\r\n\x1a\n"
ENV = "CartPole-v1"


@pytest.fixture(autouse=True)
def _headless(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Any:
    """Every test in its own folder with its own Minari datasets, headless; figures closed afterwards."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    yield
    plt.close("all")


def run_cli(*args: str) -> str:
    """:return: the stdout of ``sb3-course ARGS`` run in-process; the test fails on any exit status"""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exit_:
            code = exit_.code
        else:
            code = 0
    assert code == 0, f"sb3-course {args[0]} exited with {code}: {err.getvalue()}"
    return out.getvalue()


# ---- collect --------------------------------------------------------------------------------------------------------


def lit_band(t: int) -> np.ndarray:
    """:return: the image of step ``t`` of :class:`LitBandEnv`"""
    image = np.zeros((32, 32, 1), dtype=np.uint8)
    image[4 * (t % 8) : 4 * (t % 8) + 4] = 255
    return image


class LitBandEnv(gym.Env):
    """
    (32, 32, 1) uint8 images (the smallest Minari takes for images) of 8 bands of 4 rows, band ``t`` lit (255) at step
    ``t``, the rest 0; ends after 8 steps.
    """

    observation_space = spaces.Box(0, 255, shape=(32, 32, 1), dtype=np.uint8)
    action_space = spaces.Discrete(2)

    def _obs(self) -> np.ndarray:
        return lit_band(self.t)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return self._obs(), 1.0, self.t == 8, False, {}


IMAGE_ENV = "CollectLitBand-v0"
if IMAGE_ENV not in gym.registry:
    # (an entry point by name: Minari stores the env's spec in the dataset)
    gym.register(IMAGE_ENV, entry_point=f"{__name__}:LitBandEnv")


@pytest.mark.parametrize("algo", TABULAR)
def test_collect_with_a_tabular_model(algo: type[TabularAlgorithm]) -> None:
    # predict on one Discrete observation returns a 0-d array, which FrozenLake's step cannot use as a key
    model = algo("TabularPolicy", "FrozenLake-v1", seed=0)
    table = model.policy.numpy_table()
    table[:] = np.random.default_rng(0).random(table.shape)  # a greedy policy that is not always the first action
    dataset = collect_dataset("FrozenLake-v1", "test/tabular-v0", 30, model=model)
    assert dataset.total_steps == 30
    for episode in dataset.iterate_episodes():
        # the greedy actions of the model in the states it was in
        np.testing.assert_array_equal(episode.actions, table[episode.observations[:-1]].argmax(axis=1))


def test_collect_stores_images_as_they_are() -> None:
    # Minari's default JPEG encoding is lossy, and fails on (H, W, 1) images
    dataset = collect_dataset(IMAGE_ENV, "test/images-v0", 20)
    assert dataset.total_steps == 20
    episodes = list(dataset.iterate_episodes())
    assert [len(episode.actions) for episode in episodes] == [8, 8, 4]
    for episode in episodes:
        assert episode.observations.dtype == np.uint8
        for t, image in enumerate(episode.observations):
            np.testing.assert_array_equal(image, lit_band(t))
    assert minari.load_dataset("test/images-v0").total_steps == 20


# ---- all-plots, plot-from-file --------------------------------------------------------------------------------------


def write_runs(logs: Path, results: list[np.ndarray]) -> None:
    """One run folder of ``reinforce`` on CartPole per array of returns (n_eval, n_episodes), evaluated every 100 steps."""
    for index, returns in enumerate(results, start=1):
        folder = logs / "reinforce" / f"{ENV}_{index}"
        folder.mkdir(parents=True)
        timesteps = 100 * np.arange(1, len(returns) + 1)
        np.savez(folder / "evaluations.npz", timesteps=timesteps, results=returns, ep_lengths=np.ones_like(returns))


def all_plots(logs: Path, output: Path) -> tuple[float, float, dict[str, Any]]:
    """:return: the mean +/- standard error of the table's row, and the post-processed results of the run folders"""
    out = run_cli("all-plots", "-a", "reinforce", "-e", ENV, "-f", str(logs), "-o", str(output), "--no-display")
    row = re.search(rf"^\|{ENV}\s*\|\s*(\S+) \+/- (\S+)\s*\|", out, re.MULTILINE)
    assert row is not None, out
    with open(f"{output}.pkl", "rb") as file:
        saved = pickle.load(file)
    return float(row[1]), float(row[2]), saved[ENV][f"REINFORCE-{logs}"]


def test_all_plots_one_run_one_episode(tmp_path: Path) -> None:
    # the zoo squeezes the (1, 1) array of last evaluations to a scalar, then averages its axis -1
    write_runs(tmp_path / "logs", [np.array([[10.0], [30.0]])])
    mean, std_error, saved = all_plots(tmp_path / "logs", tmp_path / "results")
    assert (mean, std_error) == (30.0, 0.0)
    np.testing.assert_array_equal(saved["last_evals"], [30.0])
    np.testing.assert_array_equal(saved["mean"], [10.0, 30.0])


def test_all_plots_several_runs_one_episode(tmp_path: Path) -> None:
    # the zoo's squeeze made the last evaluations of 3 runs one number (their mean), and its standard error 0
    write_runs(tmp_path / "logs", [np.array([[0.0], [value]]) for value in (10.0, 20.0, 60.0)])
    mean, std_error, saved = all_plots(tmp_path / "logs", tmp_path / "results")
    assert (mean, std_error) == (30.0, round(np.std([10.0, 20.0, 60.0]) / np.sqrt(3)))
    np.testing.assert_array_equal(np.sort(saved["last_evals"]), [10.0, 20.0, 60.0])


@pytest.mark.parametrize("n_episodes", [1, 3])
def test_plot_from_file_one_seed(tmp_path: Path, n_episodes: int) -> None:
    # the zoo's all_plots stores one run's last evaluations as a scalar, which its plot_from_file skips, then fails
    write_runs(tmp_path / "logs", [np.full((2, n_episodes), 7.0)])
    all_plots(tmp_path / "logs", tmp_path / "results")
    run_cli("plot-from-file", "-i", str(tmp_path / "results"), "-o", str(tmp_path / "figure"), "--format", "png")
    assert (tmp_path / "figure").read_bytes()[:8] == PNG


def test_plot_from_file_reads_what_the_zoo_wrote(tmp_path: Path) -> None:
    # a file of rl_zoo3's own all_plots for one run: its last evaluations a scalar, one per run in mean_per_eval
    entry = dict(timesteps=np.array([100, 200]), mean=np.array([1.0, 7.0]), std_error=np.zeros(2),
                 last_evals=np.float64(7.0), std_error_last_eval=0.0, mean_per_eval=np.array([[1.0], [7.0]]))  # fmt: skip
    table = {"headers": ["Environments", "REINFORCE"], "value_matrix": [["", "logs"], [ENV, "7 +/- 0"]]}
    with open(tmp_path / "zoo.pkl", "wb") as file:
        pickle.dump({ENV: {"REINFORCE-logs": entry}, "results_table": table}, file)
    run_cli("plot-from-file", "-i", str(tmp_path / "zoo"), "-o", str(tmp_path / "figure"), "--format", "png")
    assert (tmp_path / "figure").read_bytes()[:8] == PNG


# the returns of the runs: (n_runs, n_eval, n_episodes)
RUNS = st.tuples(st.integers(1, 4), st.integers(2, 4), st.integers(1, 3)).flatmap(
    lambda shape: hnp.arrays(np.float64, shape, elements=st.integers(-500, 500).map(float))
)


@given(results=RUNS)
def test_all_plots_statistics(results: np.ndarray) -> None:
    """
    Whatever the number of runs, of evaluations and of episodes per evaluation: one last score per run (the mean of
    its last evaluation's episodes), the table's mean +/- standard error of those, and the mean curve over all.
    """
    n_runs, n_eval, _ = results.shape
    last = results[:, -1].mean(axis=1)
    with tempfile.TemporaryDirectory() as folder, pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.chdir(folder)
        write_runs(Path(folder) / "logs", list(results))
        mean, std_error, saved = all_plots(Path(folder) / "logs", Path(folder) / "results")
    plt.close("all")
    np.testing.assert_allclose(np.sort(saved["last_evals"]), np.sort(last))
    np.testing.assert_allclose(saved["std_error_last_eval"], np.std(last) / np.sqrt(n_runs))
    np.testing.assert_allclose(saved["mean"], results.mean(axis=(0, 2)))
    assert saved["mean_per_eval"].shape == (n_eval, n_runs)
    # the table rounds to integers
    assert abs(mean - last.mean()) <= 0.5 + 1e-9 and abs(std_error - np.std(last) / np.sqrt(n_runs)) <= 0.5 + 1e-9


class _Payload:
    """A pickle that runs ``os.system`` when it is un-pickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch {self.marker}",))


def test_plot_from_file_unpickles_no_code(tmp_path: Path) -> None:
    # the -i file of plot-from-file is a pickle, maybe downloaded with someone's results: refused unless trusted
    marker = tmp_path / "PWNED"
    with open(tmp_path / "results.pkl", "wb") as file:
        pickle.dump({ENV: {"REINFORCE-logs": _Payload(marker)}, "results_table": {}}, file)
    args = ("plot-from-file", "-i", str(tmp_path / "results"), "-o", str(tmp_path / "figure"), "--format", "png")
    with pytest.raises(SystemExit) as exit_info:
        main(list(args))
    assert exit_info.value.code == 2
    assert not marker.exists()
    with contextlib.suppress(BaseException):
        main([*args, "--trust-pickle"])
    assert marker.exists()
