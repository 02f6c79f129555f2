"""
A zip saved by an earlier FQI loads and trains on with the same numbers. ``data/fqi_0.2.0.zip`` was saved by the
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

from sb3_course import FQI, safe_load

DATA = Path(__file__).parent / "data"


def expected() -> dict[str, Any]:
    return json.loads((DATA / "fqi_0.2.0.json").read_text())


def test_fqi_zip_saved_before_loads_and_trains_on() -> None:
    saved = expected()
    obs = np.array(saved["observations"], dtype=np.float32)
    model = FQI.load(DATA / "fqi_0.2.0.zip", env=gym.make("CartPole-v1"), device="cpu")
    assert (model.num_timesteps, model._n_iterations) == (saved["num_timesteps"], saved["n_iterations"])
    np.testing.assert_array_equal(model.q_values(obs), np.array(saved["q_values"], dtype=np.float32))
    # the saved random state is put back: the run goes on with the draws it would have made
    model.learn(100, reset_num_timesteps=False)
    np.testing.assert_array_equal(model.q_values(obs), np.array(saved["q_values_after_learn"], dtype=np.float32))


def test_fqi_zip_saved_before_safe_loads() -> None:
    saved = expected()
    obs = np.array(saved["observations"], dtype=np.float32)
    model: Any = safe_load(DATA / "fqi_0.2.0.zip", device="cpu", train_freq=50)
    assert isinstance(model, FQI) and model.double_q and model.policy.n_critics == 2
    np.testing.assert_array_equal(model.q_values(obs), np.array(saved["q_values"], dtype=np.float32))
