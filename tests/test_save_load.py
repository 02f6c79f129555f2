"""
Saving and loading our five algorithms, adapted from SB3's tests/test_save_load.py: one matrix of models
(``SAVE_LOAD_CASES``), then what only one algorithm saves (REINFORCE's moving-average baseline, FQI's replay buffer,
the tabular methods' numpy view of the table). FQI's datasets and collection models: test_fqi_offline.py and
test_fqi_collection.py.
"""

import io
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from operator import attrgetter
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers.algos import TABULAR
from helpers.asserts import assert_same_state, cpu_state_dict, greedy
from helpers.identity import FQI_EP_LENGTH, FQI_HYPERPARAMETERS, identity_env, record_buffer_sizes
from helpers.identity import identity_fqi as fqi_model
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_course import FQI, REINFORCE
from sb3_course.fqi.policies import CEMQPolicy, FQIPolicy

# ---- the models of the matrix ---------------------------------------------------------------------------------------

REINFORCE_EP_LENGTH = 8
REINFORCE_HYPERPARAMETERS = ("n_episodes", "baseline", "reward_to_go", "gamma", "baseline_decay", "n_value_epochs", "ent_coef")
TABULAR_HYPERPARAMETERS = (
    "gamma",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "learning_rate",
)


def observation_batch(kind: str) -> np.ndarray:
    return np.arange(4) if kind == "discrete" else np.linspace(-1, 1, 7, dtype=np.float32).reshape(-1, 1)


def reinforce_model(kind: str, baseline: str, **kwargs: Any) -> REINFORCE:
    params: dict[str, Any] = dict(
        n_episodes=3,
        gamma=0.95,
        reward_to_go=baseline != "mean",
        baseline=baseline,
        baseline_decay=0.7,
        n_value_epochs=3,
        ent_coef=0.01,
        learning_rate=3e-3,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    params.update(kwargs)
    return REINFORCE("MlpPolicy", identity_env(kind, REINFORCE_EP_LENGTH), **params)


def frozen_lake(n_envs: int | None = 2, seed: int = 1) -> GymEnv:
    return make_vec_env("FrozenLake-v1", n_envs=2 if n_envs is None else n_envs, seed=seed)


def tabular_model(algo: type[BaseAlgorithm], n_envs: int = 2, **kwargs: Any) -> Any:
    params: dict[str, Any] = dict(learning_rate=0.2, gamma=0.9, exploration_fraction=0.1, seed=0)
    params.update(kwargs)
    return algo("TabularPolicy", make_vec_env("FrozenLake-v1", n_envs=n_envs, seed=0), **params)


@dataclass(frozen=True)
class SaveLoadCase:
    """One model of the matrix: how to build it and its env, how long it learns, what its zip must give back."""

    id: str
    make: Callable[..., Any]
    # the env to load it with; n_envs=k: a VecEnv of k envs
    make_env: Callable[..., GymEnv]
    observations: np.ndarray
    n_steps: int
    more_steps: int
    # attributes that come back as they were saved
    saved: tuple[str, ...] = ()
    # attributes that come back with these values
    expected: dict[str, Any] = field(default_factory=dict)
    # optimizers of the policy, with a state once trained
    optimizers: tuple[str, ...] = ()
    # absolute tolerance of the loaded model's predictions ("auto" may be a GPU, whose floats differ in the last bits)
    atol: float = 1e-6


SAVE_LOAD_CASES = [
    *[
        SaveLoadCase(
            f"reinforce-{kind}-{baseline}",
            partial(reinforce_model, kind, baseline),
            partial(identity_env, kind, REINFORCE_EP_LENGTH),
            observation_batch(kind),
            n_steps=REINFORCE_EP_LENGTH * 3 * 2,
            more_steps=REINFORCE_EP_LENGTH * 3,
            saved=(*REINFORCE_HYPERPARAMETERS, "mean_baseline"),
            optimizers=("optimizer", "value_optimizer") if baseline == "value" else ("optimizer",),
        )
        for kind in ("discrete", "box")
        for baseline in ("none", "mean", "value")
    ],
    *[
        SaveLoadCase(
            f"fqi-{kind}",
            partial(fqi_model, kind),
            partial(identity_env, kind, FQI_EP_LENGTH),
            observation_batch(kind),
            n_steps=120,
            more_steps=40,
            saved=("_n_iterations", "_n_updates", "exploration_rate"),
            expected={**FQI_HYPERPARAMETERS, "train_freq.frequency": 40, "replay_buffer.buffer_size": 500},
            optimizers=("optimizer",),
            atol=1e-5,
        )
        for kind in ("discrete", "box")
    ],
    *[
        SaveLoadCase(
            algo.__name__,
            partial(tabular_model, algo, exploration_fraction=0.1, policy_kwargs=dict(initial_q=0.5)),
            frozen_lake,
            np.arange(16),
            n_steps=2000,
            more_steps=1000,
            saved=(*TABULAR_HYPERPARAMETERS, "exploration_rate"),
            expected={"policy.initial_q": 0.5},
        )
        for algo in TABULAR
    ],
]


def saved_attributes(model: BaseAlgorithm, names: tuple[str, ...] | list[str]) -> dict[str, Any]:
    return {name: attrgetter(name)(model) for name in names}


class Epsilon(BaseCallback):
    """The exploration rate at every step."""

    model: Any

    def __init__(self) -> None:
        super().__init__()
        self.rates: list[float] = []

    def _on_step(self) -> bool:
        self.rates.append(self.model.exploration_rate)
        return True


# ---- the matrix -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", SAVE_LOAD_CASES, ids=lambda case: case.id)
def test_save_load(tmp_path, case: SaveLoadCase):
    model = case.make()
    model.learn(case.n_steps)
    if isinstance(model, REINFORCE):
        assert model._n_updates == 2
        assert isinstance(model.mean_baseline, float) if model.baseline == "mean" else model.mean_baseline is None
    elif isinstance(model, FQI):
        assert model._n_iterations == 3 * 2
    else:
        assert model.exploration_rate == pytest.approx(0.05)
    obs = case.observations
    params = cpu_state_dict(model.policy)
    actions = greedy(model, obs)
    optimizer_states = {name: getattr(model.policy, name).state_dict() for name in case.optimizers}
    for state in optimizer_states.values():
        assert len(state["state"]) > 0, "Adam has no state: nothing would be checked"
    saved = saved_attributes(model, case.saved)
    table = model.q_values(obs) if type(model) in TABULAR else None
    num_timesteps = model.num_timesteps
    model.save(tmp_path / "model.zip")
    algo = type(model)
    del model

    for device in ["cpu", "auto"]:
        loaded = algo.load(tmp_path / "model.zip", env=case.make_env(), device=device)
        loaded_params = cpu_state_dict(loaded.policy)
        assert set(loaded_params) == set(params)
        for name, tensor in params.items():
            assert th.equal(tensor, loaded_params[name]), name
        np.testing.assert_allclose(greedy(loaded, obs), actions, rtol=1e-5, atol=case.atol)
        assert loaded.num_timesteps == num_timesteps
        assert saved_attributes(loaded, case.saved) == saved
        for name, value in case.expected.items():
            assert attrgetter(name)(loaded) == value, name
        for name, state in optimizer_states.items():
            assert_same_state(state, getattr(loaded.policy, name).state_dict(), name)
        if isinstance(loaded, REINFORCE) and loaded.baseline != "value":
            assert not hasattr(loaded.policy, "value_optimizer")
            assert not hasattr(loaded.policy, "value_net")
        if isinstance(loaded, FQI):
            assert isinstance(loaded.policy, FQIPolicy if isinstance(loaded.action_space, gym.spaces.Discrete) else CEMQPolicy)
            if isinstance(loaded.policy, CEMQPolicy):
                assert loaded.policy.cem_kwargs == dict(iterations=2, population=16, elite_frac=0.25, initial_std=1.0)
        if table is not None:
            np.testing.assert_array_equal(loaded.q_values(obs), table)

    # continue training: the timesteps go on, the parameters move
    n_updates, n_iterations = loaded._n_updates, getattr(loaded, "_n_iterations", 0)
    epsilon = Epsilon()
    loaded.learn(case.more_steps, reset_num_timesteps=False, callback=epsilon if algo in TABULAR else None)
    assert loaded.num_timesteps == num_timesteps + case.more_steps
    moved = cpu_state_dict(loaded.policy)
    assert any(not th.allclose(params[name], moved[name]) for name in params), "the loaded model did not learn"
    if isinstance(loaded, REINFORCE):
        assert loaded._n_updates == n_updates + 1 == 3
    elif isinstance(loaded, FQI):
        assert loaded._n_iterations == n_iterations + 2
    else:
        # the exploration schedule goes on where it was (SB3 #1629)
        assert max(epsilon.rates) == pytest.approx(0.05)
        assert table is not None and not np.array_equal(loaded.q_values(obs), table), "the loaded table did not learn"

    # loaded with another number of envs, it learns on
    other = algo.load(tmp_path / "model.zip", env=case.make_env(n_envs=3), device="cpu")
    other.learn(300, reset_num_timesteps=False)
    if algo in TABULAR:
        assert other.num_timesteps == num_timesteps + 300
    else:
        assert other.num_timesteps >= num_timesteps + 300


# (env with another observation space) per algorithm: set_env must refuse it
SET_ENV_CASES: list[tuple[str, Callable[[], Any], Callable[[], GymEnv], Callable[[], GymEnv], int]] = [
    *[
        (
            f"reinforce-{baseline}",
            partial(reinforce_model, "discrete", baseline),
            partial(identity_env, "discrete", REINFORCE_EP_LENGTH),
            partial(identity_env, "box", REINFORCE_EP_LENGTH),
            REINFORCE_EP_LENGTH * 3,
        )
        for baseline in ("none", "mean", "value")
    ],
    (
        "fqi",
        partial(fqi_model, "discrete"),
        partial(identity_env, "discrete", FQI_EP_LENGTH),
        partial(identity_env, "box", FQI_EP_LENGTH),
        40,
    ),
    *[
        (
            algo.__name__,
            partial(tabular_model, algo, n_envs=1),
            partial(gym.make, "FrozenLake-v1"),
            partial(gym.make, "Taxi-v4"),
            300,
        )
        for algo in TABULAR
    ],
]


@pytest.mark.parametrize(
    "make, make_env, make_other_env, n_steps",
    [case[1:] for case in SET_ENV_CASES],
    ids=[case[0] for case in SET_ENV_CASES],
)
def test_set_env(tmp_path, make, make_env, make_other_env, n_steps):
    model = make()
    model.learn(n_steps)
    new_env = DummyVecEnv([make_env])
    model.set_env(new_env)
    assert model.get_env() is new_env
    model.learn(n_steps, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * n_steps
    if isinstance(model, REINFORCE):
        assert model._n_updates == 2

    # a model loaded without env gets one with set_env
    model.save(tmp_path / "model.zip")
    loaded = type(model).load(tmp_path / "model.zip", device="cpu")
    assert loaded.get_env() is None
    loaded.set_env(DummyVecEnv([make_env]))
    loaded.learn(n_steps, reset_num_timesteps=False)
    assert loaded.num_timesteps == 3 * n_steps
    if isinstance(loaded, REINFORCE):
        assert loaded._n_updates == 3

    with pytest.raises(ValueError, match="Observation spaces do not match"):
        loaded.set_env(DummyVecEnv([make_other_env]))


@pytest.mark.parametrize("case", SAVE_LOAD_CASES, ids=lambda case: case.id)
def test_save_load_policy(tmp_path, case: SaveLoadCase):
    model = case.make()
    model.learn(case.more_steps)
    obs = case.observations
    policy = model.policy
    actions = greedy(policy, obs)
    policy.save(str(tmp_path / "policy.pkl"))

    for device in ["cpu", "auto"]:
        loaded = type(policy).load(str(tmp_path / "policy.pkl"), device=device)
        assert type(loaded) is type(policy)
        np.testing.assert_allclose(greedy(loaded, obs), actions, rtol=1e-5, atol=case.atol)
        loaded_params = cpu_state_dict(loaded)
        for name, tensor in cpu_state_dict(policy).items():
            assert th.allclose(tensor, loaded_params[name]), name
        if isinstance(model, REINFORCE):
            assert loaded.value_baseline == (model.baseline == "value")
            if model.baseline == "value":
                obs_tensor, _ = policy.obs_to_tensor(obs)
                with th.no_grad():
                    expected = policy.predict_values(obs_tensor)
                    values = loaded.predict_values(loaded.obs_to_tensor(obs)[0])
                assert th.allclose(expected.cpu(), values.cpu())
            else:
                with pytest.raises(ValueError, match="no critic"):
                    loaded.predict_values(loaded.obs_to_tensor(obs)[0])
        elif isinstance(loaded, CEMQPolicy):
            assert loaded.cem_kwargs == policy.cem_kwargs
            assert loaded.net_arch == [16]
        elif type(model) in TABULAR:
            np.testing.assert_array_equal(loaded.numpy_table(), policy.numpy_table())


def zip_case(case_id: str) -> SaveLoadCase:
    (case,) = [case for case in SAVE_LOAD_CASES if case.id == case_id]
    return case


# the cases whose zip is inspected: REINFORCE on Box observations, FQI, the tabular methods
ZIP_CASES = [zip_case(f"reinforce-box-{baseline}") for baseline in ("none", "mean", "value")] + [
    case for case in SAVE_LOAD_CASES if not case.id.startswith("reinforce")
]


@pytest.mark.parametrize("case", ZIP_CASES, ids=lambda case: case.id)
def test_saved_zip_is_safe_to_load(tmp_path, case: SaveLoadCase):
    """Every tensor file of the zip loads with weights_only=True, and the algorithm's own data is plain JSON."""
    model = case.make()
    model.learn(REINFORCE_EP_LENGTH * 3 * 2 if isinstance(model, REINFORCE) else 80 if isinstance(model, FQI) else 500)
    model.save(tmp_path / "model.zip")
    expected = {"policy.pth", *[f"policy.{name}.pth" for name in case.optimizers]}

    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        names = set(archive.namelist())
        assert expected | {"data"} <= names
        pth_files = {name for name in names if name.endswith(".pth")}
        assert pth_files - {"pytorch_variables.pth"} == expected
        for name in pth_files:
            th.load(io.BytesIO(archive.read(name)), weights_only=True)
        policy_state = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
        assert set(policy_state) == set(model.policy.state_dict())
        for name in case.optimizers:
            optimizer_state = th.load(io.BytesIO(archive.read(f"policy.{name}.pth")), weights_only=True)
            assert len(optimizer_state["state"]) > 0
        data = json.loads(archive.read("data"))

    # the hyperparameters and counters are plain values, not cloudpickled objects
    for name in [name for name in case.saved if "." not in name]:
        assert not isinstance(data[name], dict), name
    if isinstance(model, REINFORCE):
        if model.baseline == "mean":
            assert type(data["mean_baseline"]) is float
            assert data["mean_baseline"] == model.mean_baseline
        else:
            assert data["mean_baseline"] is None
        assert data["baseline"] == model.baseline
        assert data["n_episodes"] == 3
        assert data["reward_to_go"] is (model.baseline != "mean")
        assert data["baseline_decay"] == 0.7
        assert data["n_value_epochs"] == 3
        assert "vf_lr_schedule" not in data
        assert "rollout_buffer" not in data
    elif isinstance(model, FQI):
        assert any(name.startswith("q_net_target.") for name in policy_state)
        for name, value in FQI_HYPERPARAMETERS.items():
            assert data[name] == value, name
        # the replay buffer is not in the zip; neither are the per-round statistics
        for name in ("replay_buffer", "_losses", "_q_means", "_collection_model", "exploration_schedule"):
            assert name not in data, name
    else:
        assert set(policy_state) == {"q_table"}
        np.testing.assert_array_equal(policy_state["q_table"].numpy(), model.q_values(np.arange(16)))


class Payload:
    """An arbitrary (pickled) object: what a weights_only load must refuse."""


# the tensor file of the zip replaced by a pickled object
TAMPERED = [
    ("reinforce-value", partial(reinforce_model, "discrete", "value"), "policy.value_optimizer.pth"),
    ("fqi", partial(fqi_model, "discrete"), "policy.optimizer.pth"),
    *[(algo.__name__, partial(tabular_model, algo), "policy.pth") for algo in TABULAR],
]


@pytest.mark.parametrize("make, entry", [case[1:] for case in TAMPERED], ids=[case[0] for case in TAMPERED])
def test_load_rejects_tampered_state(tmp_path, make, entry):
    """The tensors of the zip are loaded with weights_only=True: a pickled object in them is refused."""
    model = make()
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    assert entry in entries
    buffer = io.BytesIO()
    th.save({"state": {}, "param_groups": [], "evil": Payload()}, buffer)
    entries[entry] = buffer.getvalue()
    with zipfile.ZipFile(tmp_path / "tampered.zip", "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    with pytest.raises(Exception, match=r"(?i)weights_only|unsupported global"):
        type(model).load(tmp_path / "tampered.zip", device="cpu")


# ---- REINFORCE: the moving-average baseline -------------------------------------------------------------------------


@pytest.mark.parametrize("baseline", ["none", "mean", "value"])
def test_reinforce_mean_baseline_keeps_moving_after_load(tmp_path, baseline):
    """The loaded moving average is the one the next update starts from (not re-initialised)."""
    model = reinforce_model("discrete", baseline)
    model.learn(REINFORCE_EP_LENGTH * 3)
    model.save(tmp_path / "model.zip")
    loaded = REINFORCE.load(tmp_path / "model.zip", env=identity_env("discrete", REINFORCE_EP_LENGTH), device="cpu")
    if baseline != "mean":
        assert loaded.mean_baseline is None
        return
    b_before = loaded.mean_baseline
    loaded.learn(REINFORCE_EP_LENGTH * 3, reset_num_timesteps=False)
    batch_mean = loaded.logger.name_to_value["train/baseline"]
    # the batch used the saved b, then the moving average was updated once
    assert batch_mean == pytest.approx(b_before)
    assert loaded.mean_baseline != b_before


# ---- FQI: the replay buffer and the exploration schedule ------------------------------------------------------------


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqi_replay_buffer_round_trip(tmp_path, kind):
    model = fqi_model(kind, buffer_size=100)
    model.learn(80)
    buffer = model.replay_buffer
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = fqi_model(kind, buffer_size=100, seed=1)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    other = loaded.replay_buffer
    assert other is not buffer
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(other, name), getattr(buffer, name), err_msg=name)
    assert (other.pos, other.full, other.size()) == (buffer.pos, buffer.full, 80)
    assert other.device == loaded.device
    if kind == "box":
        # Box actions stay scaled to [-1, 1] in the buffer
        assert np.abs(other.actions).max() <= 1.0
    loaded.learn(40)
    assert loaded.replay_buffer is other and other.full


@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_fqi_n_critics_round_trip(tmp_path, kind):
    """Two Q-networks are saved and loaded as two (batched): the same n_critics, every weight, the same greedy actions."""
    policy_kwargs = dict(net_arch=[16], n_critics=2)
    if kind == "box":
        policy_kwargs.update(cem_population=16, cem_iterations=2, cem_elite_frac=0.25)
    model = fqi_model(kind, policy_kwargs=policy_kwargs)
    model.learn(80)
    model.save(tmp_path / "model.zip")
    loaded = FQI.load(tmp_path / "model.zip", device="cpu")
    assert loaded.policy.n_critics == 2
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    single = fqi_model(kind).policy.state_dict()
    # one batched tensor per layer: the keys of one network (Box: qf.* for qf0.*), each holding both networks
    assert saved.keys() == restored.keys() and len(saved) == len(single)
    assert all(value.shape[0] == 2 for name, value in saved.items() if "features_extractor" not in name)
    for name, value in saved.items():
        th.testing.assert_close(restored[name], value)
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_fqi_load_with_small_buffer(tmp_path, monkeypatch):
    """FQI.load(path, buffer_size=1) (what enjoy does) allocates no buffer of the saved size."""
    model = fqi_model("discrete", buffer_size=100_000)
    model.save(tmp_path / "model.zip")
    sizes = record_buffer_sizes(monkeypatch)
    loaded = FQI.load(tmp_path / "model.zip", device="cpu", buffer_size=1)
    assert loaded.replay_buffer.buffer_size == 1
    assert sizes == [1]
    assert FQI.load(tmp_path / "model.zip", device="cpu").replay_buffer.buffer_size == 100_000


class RolloutRates(BaseCallback):
    """The exploration rate at the end of every collection round."""

    model: Any

    def __init__(self) -> None:
        super().__init__()
        self.rates: list[float] = []

    def _on_rollout_end(self) -> None:
        self.rates.append(self.model.exploration_rate)

    def _on_step(self) -> bool:
        return True


def test_fqi_exploration_continues_after_reload(tmp_path):
    """SB3 #1629: with reset_num_timesteps=False the schedule goes on from the saved progress, it does not restart."""
    kwargs = dict(exploration_fraction=0.5, exploration_initial_eps=1.0, exploration_final_eps=0.05)
    model = fqi_model("discrete", **kwargs)
    model.learn(200)
    assert model.exploration_rate == pytest.approx(0.05)
    model.save(tmp_path / "model.zip")

    continued = RolloutRates()
    model.learn(200, reset_num_timesteps=False, callback=continued)
    loaded = FQI.load(tmp_path / "model.zip", env=identity_env("discrete", FQI_EP_LENGTH), device="cpu")
    after_load = RolloutRates()
    loaded.learn(200, reset_num_timesteps=False, callback=after_load)
    assert after_load.rates == pytest.approx(continued.rates)
    # 200 of 400 steps done: past the exploration fraction, epsilon stays at its final value
    assert after_load.rates == pytest.approx([0.05] * 5)
    # the check can fail: a restart explores again
    restarted = RolloutRates()
    FQI.load(tmp_path / "model.zip", env=identity_env("discrete", FQI_EP_LENGTH), device="cpu").learn(200, callback=restarted)
    assert restarted.rates[0] > 0.5


# ---- the tabular methods: the numpy view of the table ---------------------------------------------------------------


@pytest.mark.parametrize("algo", TABULAR)
def test_tabular_load_then_learn_with_numpy_view(tmp_path, algo):
    """The numpy view used by the steps is the loaded parameter's memory, not a stale copy."""
    model = tabular_model(algo, n_envs=1, exploration_fraction=0.5)
    model.learn(500)
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=make_vec_env("FrozenLake-v1", n_envs=1, seed=0))
    loaded.learn(500, reset_num_timesteps=False)
    assert np.shares_memory(loaded._q, loaded.policy.q_table.detach().numpy())
    np.testing.assert_array_equal(loaded._q, loaded.q_values(np.arange(16)))
