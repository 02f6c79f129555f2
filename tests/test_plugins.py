"""
Plugins (docs/plugins.md), proved with real packages: a plugin distribution is built here (its own pyproject.toml
declaring an entry point of ``sb3_course.algorithms``, a subclass of SB3's A2C, a features extractor named in its yml,
an Optuna sampler), installed with pip into a folder put on ``PYTHONPATH``, and every command runs on it through the
real ``sb3-course`` entry point in a subprocess; a second distribution clashes on purpose (with a stock zoo name and
with the first plugin) and declares a plugin that fails to import; an ad hoc ``--algo module:Class`` is importable
without being installed. Tiny budgets: the code paths, not the learning.
"""

import ast
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from helpers.launcher import headless_env, output

from sb3_course import AlgorithmPlugin
from sb3_course.common.plugin import PluginError
from sb3_course.common.safe_files import read_zoo_yaml
from sb3_course.launcher import registry

SCRIPT = Path(sys.executable).parent / "sb3-course"
ZIP = Path("logs", "my_a2c", "CartPole-v1_1", "CartPole-v1.zip")
TINY_EVAL = ["--eval-episodes", "1", "--num-threads", "1"]

PLUGIN_FILES = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "my-a2c-plugin"
        version = "0.1"

        [project.entry-points."sb3_course.algorithms"]
        my_a2c = "my_a2c_plugin:PLUGIN"

        [tool.setuptools]
        packages = ["my_a2c_plugin"]

        [tool.setuptools.package-data]
        my_a2c_plugin = ["hyperparams/*.yml"]
        """,
    # the entry point's module imports no torch: the class is named as a string
    "my_a2c_plugin/__init__.py": """
        from sb3_course import AlgorithmPlugin

        PLUGIN = AlgorithmPlugin(
            "my_a2c_plugin.algo:MyA2C",
            hyperparams="my_a2c_plugin:hyperparams/my_a2c.yml",
            sampler="my_a2c_plugin.tuning:sample_my_a2c_params",
            converter="my_a2c_plugin.tuning:convert_my_a2c_params",
            zoo_names={"TinyExtractor": "my_a2c_plugin.algo:TinyExtractor"},
        )
        """,
    "my_a2c_plugin/algo.py": """
        from stable_baselines3 import A2C
        from stable_baselines3.common.torch_layers import FlattenExtractor


        class TinyExtractor(FlattenExtractor):
            pass


        class MyA2C(A2C):
            def learn(self, *args, **kwargs):
                print("MyA2C.learn", flush=True)
                return super().learn(*args, **kwargs)
        """,
    "my_a2c_plugin/tuning.py": """
        def convert_my_a2c_params(params):
            return {"learning_rate": params["learning_rate"], "n_steps": params["n_steps"]}


        def sample_my_a2c_params(trial, n_actions, n_envs, additional_args):
            return convert_my_a2c_params({
                "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-2, log=True),
                "n_steps": trial.suggest_categorical("n_steps", [4, 8]),
            })
        """,
    "my_a2c_plugin/hyperparams/my_a2c.yml": """
        CartPole-v1:
          n_timesteps: 256
          policy: 'MlpPolicy'
          n_envs: 1
          n_steps: 8
          policy_kwargs: "dict(net_arch=[8], features_extractor_class=TinyExtractor)"
        """,
}
CLASH_FILES = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "clash-plugin"
        version = "0.1"

        [project.entry-points."sb3_course.algorithms"]
        ppo = "clash_plugin:Algo"
        my_a2c = "clash_plugin:Algo"
        broken = "no_such_package.mod:Algo"

        [tool.setuptools]
        packages = ["clash_plugin"]
        """,
    "clash_plugin/__init__.py": """
        from stable_baselines3 import PPO as Algo
        """,
}
# importable (on PYTHONPATH), not installed
AD_HOC_FILES = {
    "adhoc_ppo.py": """
        from pathlib import Path

        from stable_baselines3 import PPO

        from sb3_course import AlgorithmPlugin


        class AdHocPPO(PPO):
            pass


        PLUGIN = AlgorithmPlugin(AdHocPPO, hyperparams=Path(__file__).with_name("adhoc.yml"))
        """,
    "adhoc.yml": """
        CartPole-v1:
          n_timesteps: 64
          policy: 'MlpPolicy'
          n_envs: 1
          n_steps: 32
          batch_size: 32
          n_epochs: 1
        """,
}


def _write(folder: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(textwrap.dedent(text).lstrip())
    return folder


def _pip_install(source: Path, site: Path) -> Path:
    """Install the distribution of ``source`` into ``site`` (its dist-info is what importlib.metadata finds there)."""
    command = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
               "--disable-pip-version-check", "-q", "--target", str(site), str(source)]  # fmt: skip
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False, env=headless_env())
    assert proc.returncode == 0, output(proc)
    return site


@pytest.fixture(scope="module")
def sites(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The installed plugin, the clashing one, the sources of the first (importable, not installed), the ad hoc folder."""
    root = tmp_path_factory.mktemp("plugins")
    plugin_source = _write(root / "my-a2c-plugin", PLUGIN_FILES)
    # the package alone, without the metadata a build leaves beside it: importable, not installed
    shutil.copytree(plugin_source / "my_a2c_plugin", root / "importable" / "my_a2c_plugin")
    return {
        "plugin": _pip_install(plugin_source, root / "site"),
        "clash": _pip_install(_write(root / "clash-plugin", CLASH_FILES), root / "clash-site"),
        "source": root / "importable",
        "adhoc": _write(root / "adhoc", AD_HOC_FILES),
    }


def run(*args: str, cwd: Path, path: list[Path], timeout: float = 240, **env: str) -> subprocess.CompletedProcess:
    """``sb3-course ARGS`` with ``path`` as ``PYTHONPATH`` (``python`` instead when ``args`` start with ``-c``)."""
    command = [sys.executable] if args[0] == "-c" else [str(SCRIPT)]
    environ = headless_env(PYTHONPATH=":".join(map(str, path)), MINARI_DATASETS_PATH=str(cwd / "minari"), **env)
    return subprocess.run([*command, *args], cwd=cwd, env=environ, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def trained(sites: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    """The plugin's algorithm trained by ``sb3-course train`` with its shipped hyperparameters: its folder and output."""
    root = tmp_path_factory.mktemp("trained")
    proc = run("train", "--algo", "my_a2c", "--env", "CartPole-v1", "--seed", "0", "--eval-freq", "128", *TINY_EVAL,
               "-f", "logs", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    return root, proc


def test_stock_algos_are_the_zoos() -> None:
    """The stock names the registry knows without importing the zoo are the keys of ``rl_zoo3.utils.ALGOS``."""
    import importlib.util

    spec = importlib.util.find_spec("rl_zoo3.utils")
    assert spec is not None and spec.origin is not None
    tree = ast.parse(Path(spec.origin).read_text())
    (table,) = [
        node.value for node in ast.walk(tree) if isinstance(node, ast.AnnAssign) and ast.unparse(node.target) == "ALGOS"
    ]
    assert isinstance(table, ast.Dict)
    assert [ast.literal_eval(key) for key in table.keys if key is not None] == list(registry.STOCK_ALGOS)


LISTING = """
import contextlib, io, sys
from sb3_course.launcher import main
for argv in (["--help"], ["algorithms", "--env", "CartPole-v1"]):
    with contextlib.redirect_stdout(io.StringIO()) as out:
        main(argv)
    print(out.getvalue())
    print("imported:", sorted({m for m in sys.modules if m.split(".")[0] in ("my_a2c_plugin", "torch", "rl_zoo3")}))
"""


def test_listing_imports_no_plugin(sites: dict[str, Path], tmp_path: Path) -> None:
    """``--help`` reads the metadata only; ``sb3-course algorithms`` imports the entry points, not the classes nor torch."""
    proc = run("-c", LISTING, cwd=tmp_path, path=[sites["plugin"]])
    assert proc.returncode == 0, output(proc)
    help_text, listing = proc.stdout.split("imported: ")[:2]
    assert "my_a2c" in help_text and listing.startswith("[]"), output(proc)
    assert proc.stdout.rstrip().endswith("imported: ['my_a2c_plugin']"), output(proc)
    rows = {line.split()[0]: line.split(maxsplit=1)[1] for line in listing.splitlines()[1:] if line.strip()}
    assert rows["my_a2c"].split() == ["my-a2c-plugin", "0.1", "yes"], output(proc)
    assert rows["reinforce"].startswith("sb3-course ") and rows["reinforce"].endswith("yes")
    assert rows["qlearning"].endswith("default entry") and rows["a2c"].startswith("zoo (rl-zoo3 ")
    assert set(registry.STOCK_ALGOS) < set(rows)


def test_train_with_the_plugins_hyperparameters(trained: tuple[Path, subprocess.CompletedProcess]) -> None:
    root, proc = trained
    assert "MyA2C.learn" in proc.stdout, output(proc)
    assert "Loading hyperparameters from:" in proc.stdout and "my_a2c_plugin/hyperparams/my_a2c.yml" in proc.stdout
    assert (root / ZIP).is_file()
    config = read_zoo_yaml(root / ZIP.parent / "CartPole-v1" / "config.yml")
    assert "TinyExtractor" in str(dict(config)["policy_kwargs"])  # a zoo name of the plugin, evaluated by the zoo


def test_resume(trained: tuple[Path, subprocess.CompletedProcess], sites: dict[str, Path], tmp_path: Path) -> None:
    shutil.copytree(trained[0] / "logs", tmp_path / "logs")
    proc = run("train", "--algo", "my_a2c", "--env", "CartPole-v1", "-i", str(ZIP), "--resume", "-n", "64",
               "--eval-freq", "32", *TINY_EVAL, "-f", "logs", cwd=tmp_path, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert "Resuming at num_timesteps=256 for 64 more steps" in proc.stdout, output(proc)


def test_enjoy_and_record_video(trained: tuple[Path, subprocess.CompletedProcess], sites: dict[str, Path]) -> None:
    """The safe loading takes the installed plugin's class and the extractor its zoo_names declare."""
    root, _ = trained
    proc = run("enjoy", "--algo", "my_a2c", "--env", "CartPole-v1", "-f", "logs", "--exp-id", "1", "--no-render",
               "-n", "200", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert f"Loading {ZIP}" in proc.stdout and "Mean reward:" in proc.stdout, output(proc)
    proc = run("record-video", "--algo", "my_a2c", "--env", "CartPole-v1", "-f", "logs", "--exp-id", "1", "-n", "20",
               "-o", "videos", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert len(list((root / "videos").glob("*.mp4"))) == 1, output(proc)


SAFE_LOAD = f"""
from sb3_course import safe_load
from sb3_course.common.saved_fields import UnsafeFileError
from my_a2c_plugin.algo import MyA2C
try:
    model = safe_load({str(ZIP)!r}, algo="my_a2c")
    print("by name:", type(model).__name__, type(model.policy.features_extractor).__name__)
except ValueError as error:
    print("by name: refused:", error)
try:
    model = safe_load({str(ZIP)!r}, algo=MyA2C)
    print("by class:", type(model).__name__, type(model.policy.features_extractor).__name__)
except UnsafeFileError as error:
    print("by class: refused:", error)
"""


def test_safe_load_grows_with_what_is_installed(
    trained: tuple[Path, subprocess.CompletedProcess], sites: dict[str, Path]
) -> None:
    """The same zip, the same importable module: its classes are accepted only once the plugin is installed."""
    root, _ = trained
    proc = run("-c", SAFE_LOAD, cwd=root, path=[sites["plugin"]])
    assert proc.returncode == 0, output(proc)
    assert "by name: MyA2C TinyExtractor" in proc.stdout and "by class: MyA2C TinyExtractor" in proc.stdout
    proc = run("-c", SAFE_LOAD, cwd=root, path=[sites["source"]])  # importable, not installed
    assert proc.returncode == 0, output(proc)
    assert "by name: refused: Unknown algorithm 'my_a2c'" in proc.stdout, output(proc)
    # the class given by the caller is taken; the extractor the zip names is not
    assert "by class: refused:" in proc.stdout and "policy_kwargs.features_extractor_class" in proc.stdout, output(proc)


def test_plots(trained: tuple[Path, subprocess.CompletedProcess], sites: dict[str, Path], tmp_path: Path) -> None:
    root, _ = trained
    proc = run("plot-train", "--algo", "my_a2c", "--env", "CartPole-v1", "-f", "logs", "-w", "2",
               "-o", str(tmp_path / "train.png"), cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0 and (tmp_path / "train.png").is_file(), output(proc)
    proc = run("all-plots", "-a", "my_a2c", "-e", "CartPole-v1", "-f", "logs", "-o", str(tmp_path / "results"),
               "--no-display", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0 and (tmp_path / "results.pkl").is_file(), output(proc)


def test_optimize_with_the_plugins_sampler(sites: dict[str, Path], tmp_path: Path) -> None:
    """``-optimize`` on a shared study with seeds per trial, then ``--trial-id`` through the plugin's converter."""
    import optuna

    study = ["--storage", "logs/study.log", "--study-name", "tiny"]
    proc = run("train", "--algo", "my_a2c", "--env", "CartPole-v1", "-optimize", "--n-trials", "2", "-n", "64",
               "--n-evaluations", "1", "--sampler", "random", "--pruner", "none", "--no-optim-plots",
               "--seeds-per-trial", "2", "--seed", "0", *TINY_EVAL, "-f", "logs", *study, cwd=tmp_path,
               path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert "Number of finished trials:  2" in proc.stdout, output(proc)
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(tmp_path / "logs/study.log")))
    trials = optuna.load_study(study_name="tiny", storage=storage).trials
    assert [len(trial.user_attrs["seed_scores"]) for trial in trials] == [2, 2]
    proc = run("train", "--algo", "my_a2c", "--env", "CartPole-v1", "-n", "64", "--trial-id", "1", *study,
               "--eval-freq", "32", *TINY_EVAL, "-f", "trained", cwd=tmp_path, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    (config,) = (tmp_path / "trained" / "my_a2c").glob("CartPole-v1_1/CartPole-v1/config.yml")
    saved = dict(read_zoo_yaml(config))
    assert (saved["learning_rate"], saved["n_steps"]) == (trials[1].params["learning_rate"], trials[1].params["n_steps"])


def test_compare_plugin_ours_stock_and_ad_hoc(sites: dict[str, Path], tmp_path: Path) -> None:
    proc = run("compare", "--envs", "CartPole-v1", "--algos", "my_a2c", "reinforce", "a2c", "adhoc_ppo:PLUGIN",
               "--seeds", "1", "-n", "256", "--eval-freq", "128", "--eval-episodes", "1", "--jobs", "2", "--out", "cmp",
               cwd=tmp_path, path=[sites["plugin"], sites["adhoc"]], timeout=400)  # fmt: skip
    assert proc.returncode == 0, output(proc)
    report = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert sorted(run["algo"] for run in report["runs"]) == ["a2c", "adhoc_ppo.PLUGIN", "my_a2c", "reinforce"]
    assert "MyA2C.learn" in (tmp_path / "cmp/runs/my_a2c/CartPole-v1/seed_0/train.log").read_text()
    assert "| my_a2c " in (tmp_path / "cmp" / "compare.md").read_text()


def test_collect_and_evaluate_offline(trained: tuple[Path, subprocess.CompletedProcess], sites: dict[str, Path]) -> None:
    root, _ = trained
    proc = run("collect", "--env", "CartPole-v1", "--model", str(ZIP), "--algo", "my_a2c", "--n-steps", "100",
               "--dataset-id", "plugin/my-a2c-v0", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0 and "Recorded 100 steps" in proc.stdout, output(proc)
    proc = run("evaluate-offline", "--algo", "my_a2c", "--model", str(ZIP), "--dataset", "plugin/my-a2c-v0",
               "--n-iterations", "2", "--gradient-steps", "2", "--batch-size", "16", "--env", "CartPole-v1",
               "--eval-episodes", "1", cwd=root, path=[sites["plugin"]])  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert f"{ZIP}: FQE " in proc.stdout and "Monte-Carlo" in proc.stdout, output(proc)


def test_ad_hoc_algorithm_beside_broken_plugins(sites: dict[str, Path], tmp_path: Path) -> None:
    """``--algo module:Class`` with --conf-file, in ``logs/module.Class/``, while installed plugins clash or fail."""
    path = [sites["adhoc"], sites["plugin"], sites["clash"]]
    conf = str(sites["adhoc"] / "adhoc.yml")
    proc = run("train", "--algo", "adhoc_ppo:AdHocPPO", "--env", "CartPole-v1", "--conf-file", conf, "--eval-freq", "32",
               *TINY_EVAL, "-f", "logs", cwd=tmp_path, path=path)  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert (tmp_path / "logs" / "adhoc_ppo.AdHocPPO" / "CartPole-v1_1" / "CartPole-v1.zip").is_file(), output(proc)
    proc = run("enjoy", "--algo", "adhoc_ppo:AdHocPPO", "--env", "CartPole-v1", "-f", "logs", "--no-render", "-n", "50",
               cwd=tmp_path, path=path)  # fmt: skip
    assert proc.returncode == 0, output(proc)
    proc = run("train", "--algo", "adhoc_ppo:AdHocPPO", "--env", "CartPole-v1", cwd=tmp_path, path=path)
    assert proc.returncode == 2, output(proc)
    assert proc.stderr.strip().splitlines() == [
        "sb3-course train: error: --algo adhoc_ppo.AdHocPPO ships no hyperparameters (ad hoc): give --conf-file "
        "FILE.yml, in the zoo's format, e.g. {'CartPole-v1': {'policy': 'MlpPolicy', 'n_timesteps': 10000}}"
    ]


def test_broken_and_clashing_plugins(sites: dict[str, Path], tmp_path: Path) -> None:
    """Each is one line naming the plugin and the distributions, when used; ``algorithms`` lists them as broken."""
    path = [sites["plugin"], sites["clash"]]
    proc = run("train", "--algo", "broken", "--env", "CartPole-v1", cwd=tmp_path, path=path)
    assert proc.returncode == 2, output(proc)
    assert proc.stderr.strip().splitlines() == [
        "sb3-course train: error: plugin 'broken' (entry point broken = no_such_package.mod:Algo, from distribution "
        "clash-plugin 0.1) failed to import: ModuleNotFoundError: No module named 'no_such_package'"
    ]
    proc = run("enjoy", "--algo", "ppo", "--env", "CartPole-v1", cwd=tmp_path, path=path)
    assert proc.returncode == 2, output(proc)
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("sb3-course enjoy: error: plugin 'ppo' (entry point ppo = clash_plugin:Algo, from distribution "
                           "clash-plugin 0.1) has the name of a stock algorithm of rl-zoo3 2.")  # fmt: skip
    proc = run("algorithms", cwd=tmp_path, path=path)
    assert proc.returncode == 0, output(proc)
    rows = {line.split()[0]: line for line in proc.stdout.splitlines()[1:-1]}
    assert "BROKEN: plugin 'broken'" in rows["broken"] and "ModuleNotFoundError" in rows["broken"]
    assert "BROKEN: plugin 'ppo'" in rows["ppo"] and "zoo (rl-zoo3" in proc.stdout  # the zoo's ppo is listed as well
    assert (
        "my-a2c-plugin 0.1 (my_a2c = my_a2c_plugin:PLUGIN) and clash-plugin 0.1 (my_a2c = clash_plugin:Algo)"
        in (rows["my_a2c"])
    )
    assert "BROKEN" not in rows["reinforce"]


@pytest.fixture
def installed(sites: dict[str, Path], monkeypatch: pytest.MonkeyPatch):
    """Both plugin folders and the ad hoc one on this process's path, the registry read again before and after."""
    for folder in (sites["clash"], sites["plugin"], sites["adhoc"]):
        monkeypatch.syspath_prepend(str(folder))
    registry.clear_cache()
    yield
    monkeypatch.undo()
    registry.clear_cache()


@pytest.mark.usefixtures("installed")
def test_registry_in_process() -> None:
    with pytest.raises(PluginError, match=r"declared by 2 distributions, my-a2c-plugin 0\.1 .* and clash-plugin 0\.1"):
        registry.algorithm("my_a2c")
    with pytest.raises(PluginError, match=r"--algo adhoc_ppo:Nope: cannot import it \(AttributeError"):
        registry.algorithm("adhoc_ppo:Nope")
    found = registry.algorithm("adhoc_ppo:AdHocPPO")
    assert found is not None and (found.key, found.source, found.off_policy) == ("adhoc_ppo.AdHocPPO", "ad hoc", False)
    assert registry.zoo_name("adhoc_ppo:AdHocPPO") == "adhoc_ppo.AdHocPPO" and registry.zoo_name("ppo") == "ppo"
    assert registry.algorithm("nosuchalgo") is None  # left to the zoo's parser, which lists the choices
    reinforce = registry.algorithm("reinforce")
    assert reinforce is not None and reinforce.source.startswith("sb3-course ")
    # a plugin that fails to import or clashes is left out of the zoo's tables; the others are there
    assert {found.key for found in registry.installed()} >= {"reinforce", "fqi"}
    assert not {"broken", "my_a2c", "ppo"} & {found.key for found in registry.installed() if found.plugin is not None}


def test_algorithm_plugin_checks_its_fields() -> None:
    plugin = AlgorithmPlugin("stable_baselines3:DQN", hyperparams="sb3_course.hyperparams:fqi.yml")
    assert plugin.conf_file() is not None and plugin.conf_file().name == "fqi.yml"  # type: ignore[union-attr]
    assert plugin.is_off_policy(plugin.algorithm_class())  # derived: DQN is an OffPolicyAlgorithm
    assert AlgorithmPlugin("stable_baselines3:DQN", off_policy=False).is_off_policy(plugin.algorithm_class()) is False
    for kwargs, field in [
        ({"algorithm": "stable_baselines3.DQN"}, "algorithm"),
        ({"algorithm": "x:Y", "hyperparams": "fqi.yml"}, "hyperparams"),
        ({"algorithm": "x:Y", "sampler": "not a path"}, "sampler"),
        ({"algorithm": "x:Y", "off_policy": "yes"}, "off_policy"),
        ({"algorithm": "x:Y", "zoo_names": {"not a name": "x:y"}}, "zoo_names"),
    ]:
        with pytest.raises(TypeError, match=f"AlgorithmPlugin\\({field}="):
            AlgorithmPlugin(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="not a subclass of stable_baselines3's BaseAlgorithm"):
        AlgorithmPlugin("sb3_course.policies:DQN2013CNN").algorithm_class()
