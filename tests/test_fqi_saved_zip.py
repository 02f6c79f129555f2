"""
A zip saved by an earlier FQI loads and trains on with the same numbers (up to float rounding: 0.2.x evaluated its
critics one after the other, this code in one batched pass). ``data/fqi_0.2.0.zip`` was saved by the
code of commit 8b2fba6 (0.2.0 and its unreleased changes, before FQI was split by responsibility), re-compressed
(deflate) to stay small; ``data/fqi_0.2.0.json`` holds the Q-values that code gave on fixed observations, after
loading and after 100 more steps. The model::

    FQI("MlpPolicy", "CartPole-v1", train_freq=50, n_iterations=2, gradient_steps=5, batch_size=16, learning_starts=50,
        buffer_size=200, policy_kwargs=dict(net_arch=[8], n_critics=2), double_q=True, device="cpu", seed=0).learn(150)
"""

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from helpers.envs import SpaceEnv
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_course import FQI, safe_load
from sb3_course.common.ensemble import EnsembleCritic, EnsembleQNetwork

DATA = Path(__file__).parent / "data"


def expected() -> dict[str, Any]:
    return json.loads((DATA / "fqi_0.2.0.json").read_text())


def test_fqi_zip_saved_before_loads_and_trains_on() -> None:
    saved = expected()
    obs = np.array(saved["observations"], dtype=np.float32)
    model = FQI.load(DATA / "fqi_0.2.0.zip", env=gym.make("CartPole-v1"), device="cpu")
    assert (model.num_timesteps, model._n_iterations) == (saved["num_timesteps"], saved["n_iterations"])
    np.testing.assert_allclose(model.q_values(obs), np.array(saved["q_values"], dtype=np.float32), rtol=1e-6)
    # the saved random state is put back: the run goes on with the draws it would have made
    model.learn(100, reset_num_timesteps=False)
    after = np.array(saved["q_values_after_learn"], dtype=np.float32)
    np.testing.assert_allclose(model.q_values(obs), after, rtol=1e-5)
    # the check can fail: 100 steps move the Q-values far more than the tolerance
    assert not np.allclose(after, np.array(saved["q_values"], dtype=np.float32), rtol=1e-3)


def test_fqi_zip_saved_before_is_stacked_exactly() -> None:
    """The batched layers hold the 0.2.x networks' weights and Adam moments bit for bit (critic j at index j)."""
    _, params, _ = load_from_zip_file(DATA / "fqi_0.2.0.zip", device="cpu", load_data=False)
    old: Any = params["policy"]
    old_optimizer: Any = params["policy.optimizer"]
    model = FQI.load(DATA / "fqi_0.2.0.zip", env=gym.make("CartPole-v1"), device="cpu")
    assert isinstance(model.policy.q_net, EnsembleQNetwork)
    new = model.policy.state_dict()
    for net in ("q_net", "q_net_target"):
        for name in ("0.weight", "0.bias", "2.weight", "2.bias"):
            member_keys = [f"{net}.q_net.{name}", f"{net}.others.0.q_net.{name}"]
            assert th.equal(new[f"{net}.q_net.{name}"], th.stack([old[key] for key in member_keys]))
    old_names = [key.removeprefix("q_net.") for key in old if key.startswith("q_net.")]
    moments = model.policy.optimizer.state_dict()["state"]
    for index, (name, _) in enumerate(model.policy.q_net.named_parameters()):
        members = [old_names.index(name), old_names.index(name.replace("q_net.", "others.0.q_net.", 1))]
        for moment in ("exp_avg", "exp_avg_sq"):
            expected = th.stack([old_optimizer["state"][i][moment] for i in members])
            assert th.equal(moments[index][moment], expected)


def test_fqi_zip_saved_before_safe_loads() -> None:
    saved = expected()
    obs = np.array(saved["observations"], dtype=np.float32)
    model: Any = safe_load(DATA / "fqi_0.2.0.zip", device="cpu", train_freq=50)
    assert isinstance(model, FQI) and model.double_q and model.policy.n_critics == 2
    np.testing.assert_allclose(model.q_values(obs), np.array(saved["q_values"], dtype=np.float32), rtol=1e-6)


def test_fqi_cem_zip_saved_before_loads_and_trains_on() -> None:
    """
    ``data/fqi_cem_0.2.0.zip``: saved by the code of commit b6afe89 (the critics of CEM as separate networks), by::

        FQI("MlpPolicy", gym.make("Pendulum-v1"), train_freq=50, n_iterations=2, gradient_steps=5, batch_size=16,
            learning_starts=50, buffer_size=200, double_q=True, device="cpu", seed=0,
            policy_kwargs=dict(net_arch=[8], n_critics=2, cem_population=8, cem_iterations=2)).learn(150)
    """
    saved = json.loads((DATA / "fqi_cem_0.2.0.json").read_text())
    obs, actions = (np.array(saved[key], dtype=np.float32) for key in ("observations", "actions"))
    model = FQI.load(DATA / "fqi_cem_0.2.0.zip", env=gym.make("Pendulum-v1"), device="cpu")
    assert isinstance(model.policy.q_net, EnsembleCritic) and model.policy.n_critics == 2
    assert (model.num_timesteps, model._n_iterations) == (saved["num_timesteps"], saved["n_iterations"])
    np.testing.assert_allclose(model.action_value(obs, actions), saved["action_values"], rtol=1e-6)
    model.learn(100, reset_num_timesteps=False)
    np.testing.assert_allclose(model.action_value(obs, actions), saved["action_values_after_learn"], rtol=1e-5)
    assert not np.allclose(saved["action_values_after_learn"], saved["action_values"], rtol=1e-3)


def test_fqi_0_2_layout_with_features_extractors_converts() -> None:
    """
    Networks with features extractors of their own (an image policy, ``n_critics=2``) in the 0.2.x layout (critic 0 at
    ``q_net.*``, critic 1 at ``q_net.others.0.*``) load into the batched module as the same weights. The 0.2.x state
    dict is made here from a trained model by undoing the stacking (such a zip is megabytes; the conversion of a real
    one was checked once by hand: the same Q-values to 0.0).
    """
    env = SpaceEnv(observation_space=spaces.Box(0, 255, (36, 36, 1), np.uint8), action_space=spaces.Discrete(3))
    kwargs: dict[str, Any] = dict(buffer_size=100, train_freq=40, n_iterations=1, gradient_steps=2, batch_size=8, device="cpu")
    model = FQI("CnnPolicy", env, learning_starts=40, policy_kwargs=dict(n_critics=2), seed=0, **kwargs).learn(80)
    assert isinstance(model.policy.q_net, EnsembleQNetwork) and model.policy.q_net.extractors is not None
    batched = model.policy.state_dict()
    old: dict[str, th.Tensor] = {}
    for key, value in batched.items():
        net, rest = key.split(".", 1)
        if rest.startswith("q_net."):  # a stacked layer: member 0 at its place, member 1 under others.0
            old[key], old[f"{net}.others.0.{rest}"] = value[0], value[1]
        elif rest.startswith("extractors.0."):
            old[f"{net}.others.0.features_extractor." + rest.removeprefix("extractors.0.")] = value
        else:
            old[key] = value
    fresh = FQI("CnnPolicy", env, policy_kwargs=dict(n_critics=2), seed=1, **kwargs)
    assert not all(th.equal(value, batched[key]) for key, value in fresh.policy.state_dict().items())
    fresh.set_parameters({"policy": old}, exact_match=False)
    loaded = fresh.policy.state_dict()
    assert loaded.keys() == batched.keys()
    assert all(th.equal(loaded[key], value) for key, value in batched.items())
