"""
Seeded runs of our five algorithms are reproducible, adapted from SB3's tests/test_deterministic.py: twice in a row,
with ``DummyVecEnv`` or ``SubprocVecEnv``, and through a save / load in the middle of training (the zip holds the
random state: ``sb3_course.common.random_state``).
"""

import json
import zipfile
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers.algos import TABULAR, make_model
from helpers.callbacks import Recorder
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_course import FQI, REINFORCE
from sb3_course.common.random_state import RANDOM_STATE
from sb3_course.common.safe_load import safe_load
from sb3_course.tabular.td import PLAN_STEPS

ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    # (SB3's IdentityEnvBox draws its states from an unseeded space when n_envs > 1: not usable here)
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=10),
}
# (algorithm, env kind, options, seed, timesteps)
CASES: list[tuple[type[BaseAlgorithm], str, dict[str, Any], int, int]] = [
    *[
        (
            REINFORCE,
            kind,
            # shuffled minibatches: the critic's randperm must be seeded too
            dict(baseline=baseline, value_batch_size=8, n_value_epochs=2),
            3,
            150,
        )
        for kind in ENVS
        for baseline in ("none", "mean", "value")
    ],
    *[(FQI, kind, dict(double_q=True, exploration_fraction=0.5, train_freq=50), 3, 150) for kind in ENVS],
    *[(algo, "FrozenLake-v1", {}, 0, 2000) for algo in TABULAR],
]


def case_id(case: tuple[type[BaseAlgorithm], str, dict[str, Any], int, int]) -> str:
    algo, kind, options = case[:3]
    return "-".join([algo.__name__, kind, *([options["baseline"]] if "baseline" in options else [])])


def run(algo: type[BaseAlgorithm], kind: str, options: dict[str, Any], n_envs: int, seed: int, n_steps: int, vec_env_cls=None):
    # (the tabular runs on a toy-text env id)
    env_id = kind if algo in TABULAR else ENVS[kind]
    env = make_vec_env(env_id, n_envs=n_envs, seed=0 if algo in TABULAR else None, vec_env_cls=vec_env_cls)
    model = make_model(algo, env, seed=seed, **options)
    recorder = Recorder("actions", "rewards")
    model.learn(n_steps, callback=recorder)
    obs = env.reset()
    predictions = [model.predict(obs, deterministic=deterministic)[0] for deterministic in (True, False)]
    params = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    return model, recorder, params, predictions


@pytest.mark.parametrize("algo, kind, options, seed, n_steps", CASES, ids=[case_id(case) for case in CASES])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_deterministic_training(algo, kind, options, seed, n_steps, n_envs):
    model_1, recorder_1, params_1, predictions_1 = run(algo, kind, options, n_envs, seed, n_steps)
    model_2, recorder_2, params_2, predictions_2 = run(algo, kind, options, n_envs, seed, n_steps)

    assert model_1._n_updates > 0
    assert model_1.num_timesteps == model_2.num_timesteps
    assert len(recorder_1.records) == len(recorder_2.records) == model_1.num_timesteps // n_envs
    for record_1, record_2 in zip(recorder_1.records, recorder_2.records, strict=True):
        np.testing.assert_array_equal(record_1["actions"], record_2["actions"])
        np.testing.assert_array_equal(record_1["rewards"], record_2["rewards"])
    assert set(params_1) == set(params_2)
    for name in params_1:
        assert th.equal(params_1[name], params_2[name]), name
    for prediction_1, prediction_2 in zip(predictions_1, predictions_2, strict=True):
        np.testing.assert_array_equal(prediction_1, prediction_2)
    if algo is REINFORCE:
        assert model_1._n_updates >= 2
        assert model_1.mean_baseline == model_2.mean_baseline
        assert model_1.logger.name_to_value["train/policy_loss"] == model_2.logger.name_to_value["train/policy_loss"]
    elif algo is FQI:
        assert len(recorder_1.records) == 150 // n_envs
    else:
        np.testing.assert_array_equal(model_1.q_values(np.arange(16)), model_2.q_values(np.arange(16)))


# REINFORCE with its critic, FQI, the tabular methods
DIFFERENT_SEED_CASES = [case for case in CASES if case[0] is not REINFORCE or case[2]["baseline"] == "value"]


@pytest.mark.parametrize(
    "algo, kind, options, seed, n_steps", DIFFERENT_SEED_CASES, ids=[case_id(case) for case in DIFFERENT_SEED_CASES]
)
def test_different_seeds_differ(algo, kind, options, seed, n_steps):
    """The check above can fail: another seed gives another run."""
    _, recorder_1, params_1, _ = run(algo, kind, options, 1, seed, n_steps)
    _, recorder_2, params_2, _ = run(algo, kind, options, 1, seed + 1, n_steps)
    n = min(len(recorder_1.records), len(recorder_2.records))
    actions_1 = np.concatenate([record["actions"] for record in recorder_1.records[:n]])
    actions_2 = np.concatenate([record["actions"] for record in recorder_2.records[:n]])
    assert not np.array_equal(actions_1, actions_2)
    assert any(not th.equal(params_1[name], params_2[name]) for name in params_1)


# ---- across vec env classes ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "algo, kind, options, seed, n_steps", DIFFERENT_SEED_CASES, ids=[case_id(case) for case in DIFFERENT_SEED_CASES]
)
def test_dummy_and_subproc_vec_envs_agree(algo, kind, options, seed, n_steps):
    """
    ``SubprocVecEnv`` gives the run of ``DummyVecEnv``, bit for bit, although its rewards reach the algorithm as the
    envs return them (float64, int64 for the toy-text envs) where ``DummyVecEnv`` stores them in float32.
    """
    subproc = partial(SubprocVecEnv, start_method="fork")
    model_1, recorder_1, params_1, predictions_1 = run(algo, kind, options, 2, seed, n_steps)
    model_2, recorder_2, params_2, predictions_2 = run(algo, kind, options, 2, seed, n_steps, vec_env_cls=subproc)

    assert isinstance(model_1.get_env(), DummyVecEnv) and isinstance(model_2.get_env(), SubprocVecEnv)
    model_2.get_env().close()
    assert model_1._n_updates > 0 and model_1.num_timesteps == model_2.num_timesteps
    assert len(recorder_1.records) == len(recorder_2.records)
    for record_1, record_2 in zip(recorder_1.records, recorder_2.records, strict=True):
        np.testing.assert_array_equal(record_1["actions"], record_2["actions"])
        # (the same numbers: float32 is what DummyVecEnv and the algorithms' buffers keep)
        np.testing.assert_array_equal(record_1["rewards"], record_2["rewards"].astype(np.float32))
    assert set(params_1) == set(params_2)
    for name in params_1:
        assert th.equal(params_1[name], params_2[name]), name
    for prediction_1, prediction_2 in zip(predictions_1, predictions_2, strict=True):
        np.testing.assert_array_equal(prediction_1, prediction_2)


# ---- across a save / load in the middle of training ------------------------------------------------------------------

# (algorithm, env, options, steps of each half): every schedule constant (a schedule follows the progress of the
# current learn() call, which is not the same in one call of n steps and in two of n / 2), one env (REINFORCE's
# rollouts then end with every episode finished)
RESUME_CASES: list[tuple[type[BaseAlgorithm], str, dict[str, Any], int]] = [
    # the critic and its optimizer, minibatches shuffled
    (REINFORCE, "discrete", dict(baseline="value", value_batch_size=8, n_value_epochs=2), 150),
    # the moving-average baseline
    (REINFORCE, "box", dict(baseline="mean"), 150),
    *[
        (FQI, kind, dict(double_q=True, train_freq=50, exploration_initial_eps=0.3, exploration_final_eps=0.3), 150)
        for kind in ENVS
    ],
    # Taxi: a reward at every step (FrozenLake's table barely moves in a few thousand steps) and random first states;
    # halves of whole exploration plans (a learn() call draws PLAN_STEPS steps of exploration at a time)
    *[(algo, "Taxi-v4", dict(exploration_initial_eps=0.3, exploration_final_eps=0.3), 4 * PLAN_STEPS) for algo in TABULAR],
]
RESUME_IDS = [f"{algo.__name__}-{kind}" for algo, kind, *_ in RESUME_CASES]


def resume_env(algo: type[BaseAlgorithm], kind: str, n_envs: int = 1) -> VecEnv:
    return make_vec_env(kind, n_envs=n_envs, seed=0) if algo in TABULAR else make_vec_env(ENVS[kind], n_envs=n_envs)


def state_of(model: Any) -> dict[str, Any]:
    """What must be the same after the same training: the parameters (the Q-table for tabular), counters, baseline."""
    state: dict[str, Any] = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    state.update(num_timesteps=model.num_timesteps, n_updates=model._n_updates)
    for name in ("mean_baseline", "_n_iterations", "exploration_rate"):
        if hasattr(model, name):
            state[name] = getattr(model, name)
    return state


def assert_same(state_1: dict[str, Any], state_2: dict[str, Any]) -> None:
    assert set(state_1) == set(state_2)
    for name, value in state_1.items():
        if isinstance(value, th.Tensor):
            assert th.equal(value, state_2[name]), name
        else:
            assert value == state_2[name], name


def save(model: Any, path: Path) -> None:
    model.save(path / "model.zip")
    if isinstance(model, FQI):
        model.save_replay_buffer(path / "buffer.pkl")


def load(algo: type[BaseAlgorithm], path: Path, env: VecEnv, name: str = "model.zip") -> Any:
    """The user's load to go on training: the same env object, its episode kept (``force_reset=False``)."""
    loaded: Any = algo.load(path / name, env=env, force_reset=False)
    if algo is FQI:
        loaded.load_replay_buffer(path / "buffer.pkl")
    return loaded


def resumed_run(algo, kind, options, half, path, n_envs: int = 1, edit_zip=None):
    """
    ``learn(half)``, save (and the replay buffer), ``load(path, env=env, force_reset=False)``,
    ``learn(half, reset_num_timesteps=False)``.

    :param edit_zip: changes the saved zip's ``data`` (a dict) before it is loaded
    :return: the model at the save point, its state then, the loaded model after training, the loaded model's
        recorded second half
    """
    env = resume_env(algo, kind, n_envs)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half)
    saved = state_of(model)
    save(model, path)
    if edit_zip is not None:
        edit_data(path / "model.zip", edit_zip)
    loaded = load(algo, path, env)
    recorder = Recorder("actions", "rewards")
    loaded.learn(half, callback=recorder, reset_num_timesteps=False)
    return model, saved, loaded, recorder


def one_go_run(algo, kind, options, n_steps, n_envs: int = 1):
    model = make_model(algo, resume_env(algo, kind, n_envs), seed=3, **options)
    recorder = Recorder("actions", "rewards")
    return model.learn(n_steps, callback=recorder), recorder


def edit_data(path: Path, edit) -> None:
    """Rewrite the zip ``path`` with ``edit(data)`` as its ``data`` entry (the other entries as they are)."""
    with zipfile.ZipFile(path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    edit(data)
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)


@pytest.mark.parametrize("algo, kind, options, half", RESUME_CASES, ids=RESUME_IDS)
def test_save_load_mid_training(algo, kind, options, half, tmp_path):
    """
    ``learn(n)`` in one go and ``learn(n / 2)``, save, ``load(path, env=env, force_reset=False)``,
    ``learn(n / 2, reset_num_timesteps=False)`` draw the same actions and end with the same parameters, bit for bit:
    the zip holds the random state (``SavesRandomState``), the env's current observation (kept by
    ``force_reset=False``) and everything else (optimizers, counters, baseline, exploration), the replay buffer FQI's
    transitions.
    """
    model, saved, resumed, recorder = resumed_run(algo, kind, options, half, tmp_path)
    # (REINFORCE stops at the end of a rollout, past half: the one-go run stops where the second call does)
    one_go, one_go_recorder = one_go_run(algo, kind, options, model.num_timesteps + half)

    assert resumed.num_timesteps >= 2 * half
    assert resumed._n_updates > saved["n_updates"] > 0
    # the check can fail: the second half changed the parameters
    assert any(not th.equal(saved[name], tensor) for name, tensor in resumed.policy.state_dict().items())
    assert_same(state_of(one_go), state_of(resumed))
    second_half = one_go_recorder.records[model.num_timesteps :]
    assert len(second_half) == len(recorder.records) > 0
    for record_1, record_2 in zip(second_half, recorder.records, strict=True):
        np.testing.assert_array_equal(record_1["actions"], record_2["actions"])
        np.testing.assert_array_equal(record_1["rewards"], record_2["rewards"])
    assert RANDOM_STATE not in resumed.__dict__  # put back by learn(), not kept


@pytest.mark.parametrize(
    "carry",
    [
        pytest.param(
            None,
            marks=pytest.mark.xfail(
                strict=True,
                reason="REINFORCE's unfinished episodes (rollout_buffer) are not saved: up to max_unfinished_steps "
                "observations per env (images too), too big for the zip's plain-JSON data and not to be pickled",
            ),
        ),
        "rollout_buffer",
    ],
)
def test_reinforce_unfinished_episodes_save_load(carry, tmp_path):
    """
    Two envs: at the end of a rollout the other env is in the middle of an episode, whose first steps the zip loses
    (the continued episode then starts where the save was). Carrying the ``rollout_buffer`` by hand makes the run
    the one-go one: it is the only thing missing.
    """
    algo, kind, options, half = RESUME_CASES[0]
    env = resume_env(algo, kind, n_envs=2)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half)
    assert model.rollout_buffer.n_pending_steps > 0
    save(model, tmp_path)
    loaded = load(algo, tmp_path, env)
    if carry == "rollout_buffer":
        loaded.rollout_buffer = model.rollout_buffer
    loaded.learn(half, reset_num_timesteps=False)
    one_go, _ = one_go_run(algo, kind, options, model.num_timesteps + half, n_envs=2)
    assert_same(state_of(one_go), state_of(loaded))


@pytest.mark.parametrize("algo, kind, options, half", RESUME_CASES, ids=RESUME_IDS)
def test_random_state_is_plain_json(algo, kind, options, half, tmp_path):
    """
    The random state is a plain JSON field of the zip's ``data`` (nothing pickled: ``safe_load`` loads the zip and
    goes on with it), and the live model does not keep it after ``save()``.
    """
    env = resume_env(algo, kind)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half // 2)
    model.save(tmp_path / "model.zip")
    assert RANDOM_STATE not in model.__dict__
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        state = json.loads(archive.read("data"))[RANDOM_STATE]
    assert set(state) >= {"numpy", "random", "action_space", "torch"}
    assert ":serialized:" not in json.dumps(state)

    def leaves(value: Any) -> list[Any]:
        if isinstance(value, dict):
            return [leaf for item in value.values() for leaf in leaves(item)]
        return [leaf for item in value for leaf in leaves(item)] if isinstance(value, list) else [value]

    assert all(leaf is None or isinstance(leaf, (int, float, str)) for leaf in leaves(state))
    # the state of now: the next draws of a model loaded with it are those the live one makes next
    assert state["numpy"]["key"] == np.random.get_state()[1].tolist()

    # (FQI's train_freq is stored only as a pickle: given again)
    loaded = safe_load(
        tmp_path / "model.zip", env=env, algo=algo, **{name: options[name] for name in ["train_freq"] if name in options}
    )
    assert loaded.__dict__[RANDOM_STATE] == state
    np.random.seed(0)  # (another state: learn() puts the saved one back before the first step)
    at_start = StateAtStart()
    loaded.learn(half // 2, callback=at_start, reset_num_timesteps=False)
    assert at_start.numpy_key == state["numpy"]["key"]
    assert RANDOM_STATE not in loaded.__dict__ and loaded.num_timesteps >= 2 * (half // 2)


class StateAtStart(BaseCallback):
    """Records numpy's global state when training starts (after ``_setup_learn``, before the first step)."""

    numpy_key: list[int] | None = None

    def _on_training_start(self) -> None:
        numpy_state = np.random.get_state()
        assert isinstance(numpy_state, tuple)
        self.numpy_key = numpy_state[1].tolist()

    def _on_step(self) -> bool:
        return True


def second_half_actions(recorder: Recorder, one_go_recorder: Recorder, n_first: int) -> tuple[np.ndarray, np.ndarray]:
    """:return: the actions of a resumed run's second learn() and those of the one-go run at the same steps"""
    one_go = one_go_recorder.records[n_first : n_first + len(recorder.records)]
    return recorder.stacked("actions"), np.concatenate([record["actions"] for record in one_go])


def first_case(algo: type[BaseAlgorithm]) -> tuple[type[BaseAlgorithm], str, dict[str, Any], int]:
    return next(case for case in RESUME_CASES if case[0] is algo)


@pytest.mark.parametrize("algo", [REINFORCE, FQI, *TABULAR], ids=lambda algo: algo.__name__)
def test_load_without_random_state(algo, tmp_path):
    """
    A zip without the field (saved before it existed) loads and trains as with SB3: the generators hold the seed
    ``load()`` set, so the run is not the one-go one (the bit-identical test above can fail).
    """
    _, kind, options, half = first_case(algo)
    model, _, resumed, recorder = resumed_run(
        algo, kind, options, half, tmp_path, edit_zip=lambda data: data.pop(RANDOM_STATE)
    )
    _, one_go_recorder = one_go_run(algo, kind, options, model.num_timesteps + half)

    assert resumed.num_timesteps >= 2 * half and resumed._n_updates > model._n_updates
    actions, one_go_actions = second_half_actions(recorder, one_go_recorder, model.num_timesteps)
    assert len(actions) > 0 and not np.array_equal(actions, one_go_actions)


@pytest.mark.parametrize("algo", [REINFORCE, *TABULAR[:1]], ids=lambda algo: algo.__name__)
def test_new_run_after_load_drops_random_state(algo, tmp_path):
    """``learn()`` with ``reset_num_timesteps=True`` after ``load()`` starts a new run: that of a zip without the state."""
    _, kind, options, half = first_case(algo)
    env = resume_env(algo, kind)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half)
    model.save(tmp_path / "model.zip")
    model.save(tmp_path / "stateless.zip")
    edit_data(tmp_path / "stateless.zip", lambda data: data.pop(RANDOM_STATE))
    runs = []
    for name in ("model.zip", "stateless.zip"):
        loaded = algo.load(tmp_path / name, env=resume_env(algo, kind))
        loaded.learn(half)
        assert RANDOM_STATE not in loaded.__dict__
        runs.append(state_of(loaded))
    assert_same(*runs)


def test_save_before_learn_keeps_loaded_random_state(tmp_path):
    """A loaded model saved again before it trains saves the state it loaded, not the seed load() set: the one-go run."""
    algo, kind, options, half = first_case(TABULAR[1])
    env = resume_env(algo, kind)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half)
    model.save(tmp_path / "model.zip")
    loaded = load(algo, tmp_path, env)
    loaded.save(tmp_path / "again.zip")
    assert RANDOM_STATE in loaded.__dict__  # still to be put back by the next learn()
    again = load(algo, tmp_path, env, name="again.zip")
    again.learn(half, reset_num_timesteps=False)
    one_go, _ = one_go_run(algo, kind, options, 2 * half)
    assert_same(state_of(one_go), state_of(again))


def _cut_torch_state(data: dict[str, Any]) -> None:
    data[RANDOM_STATE]["torch"] = data[RANDOM_STATE]["torch"][:-2]


BAD_RANDOM_STATES = {
    "not a dict": lambda data: data.update({RANDOM_STATE: [1, 2, 3]}),
    "no torch": lambda data: data[RANDOM_STATE].pop("torch"),
    "torch cut": _cut_torch_state,
    "torch not mt19937": lambda data: data[RANDOM_STATE].update(torch="ff" * 5056),
    "torch not hex": lambda data: data[RANDOM_STATE].update(torch="zz"),
    "numpy key short": lambda data: data[RANDOM_STATE]["numpy"].update(key=[1, 2]),
    "numpy key negative": lambda data: data[RANDOM_STATE]["numpy"]["key"].__setitem__(0, -1),
    "numpy position": lambda data: data[RANDOM_STATE]["numpy"].update(pos=10**6),
    "random internal": lambda data: data[RANDOM_STATE]["random"].update(internal="x"),
    "action_space": lambda data: data[RANDOM_STATE]["action_space"].update(bit_generator="Philox"),
}


@pytest.mark.parametrize("edit", BAD_RANDOM_STATES.values(), ids=BAD_RANDOM_STATES.keys())
def test_bad_random_state(edit, tmp_path):
    """A malformed field (a zip from elsewhere) stops ``learn()`` with a ValueError naming it, before any step or draw."""
    algo, kind, options, half = first_case(TABULAR[0])
    env = resume_env(algo, kind)
    model = make_model(algo, env, seed=3, **options)
    model.learn(half)
    model.save(tmp_path / "model.zip")
    edit_data(tmp_path / "model.zip", edit)
    loaded = load(algo, tmp_path, env)
    numpy_state = np.random.get_state()[1].copy()
    with pytest.raises(ValueError, match=rf"Invalid {RANDOM_STATE}: expected the random state a model saves"):
        loaded.learn(half, reset_num_timesteps=False)
    assert loaded.num_timesteps == half
    np.testing.assert_array_equal(np.random.get_state()[1], numpy_state)
