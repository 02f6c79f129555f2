"""Saving and loading REINFORCE, adapted from SB3's tests/test_save_load.py."""

import io
import json
import zipfile
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_course import REINFORCE
from sb3_course.reinforce.policies import REINFORCEPolicy

BASELINES = ["none", "mean", "value"]
EP_LENGTH = 8


def make_env(kind: str):
    if kind == "discrete":
        return IdentityEnv(4, ep_length=EP_LENGTH)
    return IdentityEnvBox(ep_length=EP_LENGTH)


def observation_batch(kind: str) -> np.ndarray:
    if kind == "discrete":
        return np.arange(4)
    return np.linspace(-1, 1, 7, dtype=np.float32).reshape(-1, 1)


def make_model(kind: str, baseline: str, **kwargs: Any) -> REINFORCE:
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
    return REINFORCE("MlpPolicy", make_env(kind), **params)


def cpu_state_dict(module: th.nn.Module) -> dict[str, th.Tensor]:
    return {name: tensor.detach().cpu().clone() for name, tensor in module.state_dict().items()}


def assert_same_state(expected: Any, actual: Any, where: str = "") -> None:
    """Recursive equality of (optimizer) state dicts: tensors with allclose, the rest with ==."""
    if isinstance(expected, th.Tensor):
        assert isinstance(actual, th.Tensor), where
        assert th.allclose(expected.cpu().float(), actual.cpu().float()), where
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and set(expected) == set(actual), where
        for key in expected:
            assert_same_state(expected[key], actual[key], f"{where}/{key}")
    elif isinstance(expected, list | tuple):
        assert len(expected) == len(actual), where
        for i, (item, other) in enumerate(zip(expected, actual, strict=True)):
            assert_same_state(item, other, f"{where}[{i}]")
    else:
        assert expected == actual, where


HYPERPARAMETERS = ["n_episodes", "baseline", "reward_to_go", "gamma", "baseline_decay", "n_value_epochs", "ent_coef"]


@pytest.mark.parametrize("kind", ["discrete", "box"])
@pytest.mark.parametrize("baseline", BASELINES)
def test_save_load(tmp_path, kind, baseline):
    model = make_model(kind, baseline)
    model.learn(EP_LENGTH * 3 * 2)
    assert model._n_updates == 2
    obs = observation_batch(kind)
    params = cpu_state_dict(model.policy)
    actions, _ = model.predict(obs, deterministic=True)
    optimizer_state = model.policy.optimizer.state_dict()
    assert len(optimizer_state["state"]) > 0, "Adam has no state: nothing would be checked"
    value_optimizer_state = model.policy.value_optimizer.state_dict() if baseline == "value" else None
    hyperparameters = {name: getattr(model, name) for name in HYPERPARAMETERS}
    num_timesteps = model.num_timesteps
    mean_baseline = model.mean_baseline
    if baseline == "mean":
        assert isinstance(mean_baseline, float)
    else:
        assert mean_baseline is None

    model.save(tmp_path / "model.zip")
    del model

    for device in ["cpu", "auto"]:
        loaded = REINFORCE.load(tmp_path / "model.zip", env=make_env(kind), device=device)
        loaded_params = cpu_state_dict(loaded.policy)
        assert set(loaded_params) == set(params)
        for name, tensor in params.items():
            assert th.allclose(tensor, loaded_params[name]), name
        # (allclose, not equal: "auto" may be a GPU, whose float results differ in the last bits)
        np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, rtol=1e-5, atol=1e-6)
        assert loaded.num_timesteps == num_timesteps
        assert {name: getattr(loaded, name) for name in HYPERPARAMETERS} == hyperparameters
        assert loaded.mean_baseline == mean_baseline
        assert_same_state(optimizer_state, loaded.policy.optimizer.state_dict(), "optimizer")
        if baseline == "value":
            assert_same_state(value_optimizer_state, loaded.policy.value_optimizer.state_dict(), "value_optimizer")
        else:
            assert not hasattr(loaded.policy, "value_optimizer")
            assert not hasattr(loaded.policy, "value_net")

    # continue training: the timesteps go on, the parameters move
    loaded.learn(EP_LENGTH * 3, reset_num_timesteps=False)
    assert loaded.num_timesteps == num_timesteps + EP_LENGTH * 3
    assert loaded._n_updates == 3
    moved = cpu_state_dict(loaded.policy)
    assert any(not th.allclose(params[name], moved[name]) for name in params)


@pytest.mark.parametrize("baseline", BASELINES)
def test_mean_baseline_keeps_moving_after_load(tmp_path, baseline):
    """The loaded moving average is the one the next update starts from (not re-initialised)."""
    model = make_model("discrete", baseline)
    model.learn(EP_LENGTH * 3)
    model.save(tmp_path / "model.zip")
    loaded = REINFORCE.load(tmp_path / "model.zip", env=make_env("discrete"), device="cpu")
    if baseline != "mean":
        assert loaded.mean_baseline is None
        return
    b_before = loaded.mean_baseline
    loaded.learn(EP_LENGTH * 3, reset_num_timesteps=False)
    batch_mean = loaded.logger.name_to_value["train/baseline"]
    # the batch used the saved b, then the moving average was updated once
    assert batch_mean == pytest.approx(b_before)
    assert loaded.mean_baseline != b_before


@pytest.mark.parametrize("baseline", BASELINES)
def test_set_env(tmp_path, baseline):
    model = make_model("discrete", baseline)
    model.learn(EP_LENGTH * 3)
    new_env = DummyVecEnv([lambda: IdentityEnv(4, ep_length=EP_LENGTH)])
    model.set_env(new_env)
    assert model.get_env() is new_env
    model.learn(EP_LENGTH * 3, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * EP_LENGTH * 3
    assert model._n_updates == 2

    # a model loaded without env gets one with set_env
    model.save(tmp_path / "model.zip")
    loaded = REINFORCE.load(tmp_path / "model.zip", device="cpu")
    assert loaded.get_env() is None
    loaded.set_env(DummyVecEnv([lambda: IdentityEnv(4, ep_length=EP_LENGTH)]))
    loaded.learn(EP_LENGTH * 3, reset_num_timesteps=False)
    assert loaded.num_timesteps == 3 * EP_LENGTH * 3
    assert loaded._n_updates == 3

    with pytest.raises(ValueError, match="Observation spaces do not match"):
        loaded.set_env(DummyVecEnv([lambda: IdentityEnvBox(ep_length=EP_LENGTH)]))


@pytest.mark.parametrize("kind", ["discrete", "box"])
@pytest.mark.parametrize("baseline", BASELINES)
def test_save_load_policy(tmp_path, kind, baseline):
    model = make_model(kind, baseline)
    model.learn(EP_LENGTH * 3)
    obs = observation_batch(kind)
    policy = model.policy
    actions, _ = policy.predict(obs, deterministic=True)
    policy.save(tmp_path / "policy.pkl")

    for device in ["cpu", "auto"]:
        loaded = REINFORCEPolicy.load(tmp_path / "policy.pkl", device=device)
        assert loaded.value_baseline == (baseline == "value")
        # (allclose, not equal: "auto" may be a GPU, whose float results differ in the last bits)
        np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, rtol=1e-5, atol=1e-6)
        loaded_params = cpu_state_dict(loaded)
        for name, tensor in cpu_state_dict(policy).items():
            assert th.allclose(tensor, loaded_params[name]), name
        if baseline == "value":
            obs_tensor, _ = policy.obs_to_tensor(obs)
            with th.no_grad():
                expected = policy.predict_values(obs_tensor)
                values = loaded.predict_values(loaded.obs_to_tensor(obs)[0])
            assert th.allclose(expected.cpu(), values.cpu())
        else:
            with pytest.raises(ValueError, match="no critic"):
                loaded.predict_values(loaded.obs_to_tensor(obs)[0])


@pytest.mark.parametrize("baseline", BASELINES)
def test_saved_zip_is_safe_to_load(tmp_path, baseline):
    """Every tensor file REINFORCE adds loads with weights_only=True, and its own data is plain JSON."""
    model = make_model("box", baseline)
    model.learn(EP_LENGTH * 3 * 2)
    model.save(tmp_path / "model.zip")

    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        names = set(archive.namelist())
        expected = {"policy.pth", "policy.optimizer.pth"}
        if baseline == "value":
            expected.add("policy.value_optimizer.pth")
        assert expected <= names
        pth_files = {name for name in names if name.endswith(".pth")}
        assert pth_files - {"pytorch_variables.pth"} == expected
        for name in pth_files:
            th.load(io.BytesIO(archive.read(name)), weights_only=True)
        policy_state = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
        assert set(policy_state) == set(model.policy.state_dict())
        optimizer_state = th.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
        assert len(optimizer_state["state"]) > 0

        data = json.loads(archive.read("data"))
    if baseline == "mean":
        assert type(data["mean_baseline"]) is float
        assert data["mean_baseline"] == model.mean_baseline
    else:
        assert data["mean_baseline"] is None
    assert data["baseline"] == baseline
    assert data["n_episodes"] == 3
    assert data["reward_to_go"] is (baseline != "mean")
    assert data["baseline_decay"] == 0.7
    assert data["n_value_epochs"] == 3
    # the moving average and the hyperparameters are plain values, not cloudpickled objects
    for name in ["mean_baseline", "baseline", "n_episodes", "reward_to_go", "gamma", "baseline_decay", "n_value_epochs"]:
        assert not isinstance(data[name], dict), name
    assert "vf_lr_schedule" not in data
    assert "rollout_buffer" not in data


class Payload:
    """An arbitrary (pickled) object: what a weights_only load must refuse."""


def test_load_rejects_tampered_state(tmp_path):
    """The tensors of the zip are loaded with weights_only=True: a pickled object in them is refused."""
    model = make_model("discrete", "value")
    model.save(tmp_path / "model.zip")

    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    buffer = io.BytesIO()
    th.save({"state": {}, "param_groups": [], "evil": Payload()}, buffer)
    entries["policy.value_optimizer.pth"] = buffer.getvalue()
    with zipfile.ZipFile(tmp_path / "tampered.zip", "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    with pytest.raises(Exception, match=r"(?i)weights_only|unsupported global"):
        REINFORCE.load(tmp_path / "tampered.zip", device="cpu")
