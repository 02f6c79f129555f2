"""
Bad inputs from Python (issue 12, section 1): every hyperparameter of the algorithms, FQE, the callbacks and the
wrappers, out of range or of the wrong type (a string ``"0.99"``, None, a bool or a float where an integer is
expected, nan, inf, a negative number, 0), gets a ``ValueError`` naming the parameter, its value and what is
accepted, from the constructor: before any training step, and never a ``TypeError`` from deep inside a library.
Unsupported spaces are ``AssertionError`` s too, as SB3 raises them.
"""

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.algos import make_model, tabular_model
from helpers.datasets import DISCRETE_3, OBS_SPACE_2D, hand_made_buffer, hand_made_fqi
from helpers.envs import SpaceEnv
from stable_baselines3.common.save_util import save_to_pkl

import sb3_course
from sb3_course import FQE, FQI, REINFORCE, SARSA, ExpectedSARSA, QLearning
from sb3_course.callbacks import DatasetRecorderCallback, QValueBiasCallback, SolvedCallback
from sb3_course.common.spaces import UnsupportedSpaceError
from sb3_course.offline import collect_dataset, load_dataset
from sb3_course.tabular.policies import TabularPolicy
from sb3_course.wrappers import DiscretizeAction, OneHotObservation

NAN, INF = float("nan"), float("inf")

# ---- what each case builds, with one bad keyword argument -----------------------------------------------------------


def reinforce(**kwargs: Any) -> Any:
    return make_model(REINFORCE, **kwargs)


def fqi(**kwargs: Any) -> Any:
    return make_model(FQI, **kwargs)


def fqi_cem(**policy_kwargs: Any) -> Any:
    """FQI with Box actions: the bad argument is one of its CEM policy's."""
    return make_model(FQI, "Pendulum-v1", policy_kwargs=dict(net_arch=[16], **policy_kwargs))


def fqi_policy(**policy_kwargs: Any) -> Any:
    """FQI with Discrete actions: the bad argument is one of its policy's."""
    return make_model(FQI, policy_kwargs=dict(net_arch=[16], **policy_kwargs))


def qlearning(**kwargs: Any) -> Any:
    return tabular_model(QLearning, **kwargs)


def sarsa(**kwargs: Any) -> Any:
    return tabular_model(SARSA, **kwargs)


def expected_sarsa(**kwargs: Any) -> Any:
    return tabular_model(ExpectedSARSA, **kwargs)


def tabular_initial_q(**policy_kwargs: Any) -> Any:
    return tabular_model(QLearning, policy_kwargs=policy_kwargs)


@functools.cache
def _fqe_model() -> FQI:
    return hand_made_fqi(DISCRETE_3)


def fqe(**kwargs: Any) -> Any:
    return FQE(_fqe_model(), hand_made_buffer(DISCRETE_3), n_iterations=1, gradient_steps=1, **kwargs)


def solved(**kwargs: Any) -> Any:
    return SolvedCallback(**kwargs)


def q_bias(**kwargs: Any) -> Any:
    return QValueBiasCallback(**kwargs)


def recorder(**kwargs: Any) -> Any:
    return DatasetRecorderCallback(**{"dataset_id": "test/bad-input-v0", **kwargs})


def discretize(**kwargs: Any) -> Any:
    return DiscretizeAction(gym.make("Pendulum-v1"), **kwargs)


def collect(**kwargs: Any) -> Any:
    return collect_dataset(**{"env_id": "CartPole-v1", "dataset_id": "test/bad-input-v0", "n_steps": 10, **kwargs})


FLOAT_01 = "a float in [0, 1]"
LR = "a finite float > 0 or a schedule"

# (what builds it, the bad argument's name, its value, what the message says is accepted)
TABLE: list[tuple[Callable[..., Any], str, Any, str]] = [
    # REINFORCE
    (reinforce, "gamma", "0.99", FLOAT_01),
    (reinforce, "gamma", None, FLOAT_01),
    (reinforce, "gamma", NAN, FLOAT_01),
    (reinforce, "gamma", 1.5, FLOAT_01),
    (reinforce, "learning_rate", INF, LR),
    (reinforce, "learning_rate", NAN, LR),
    (reinforce, "learning_rate", "1e-3", LR),
    (reinforce, "learning_rate", 0, LR),
    (reinforce, "vf_learning_rate", -1e-3, f"None, {LR}"),
    (reinforce, "n_episodes", 0, "an integer >= 1"),
    (reinforce, "n_episodes", True, "an integer >= 1"),
    (reinforce, "n_episodes", 2.0, "an integer >= 1"),
    (reinforce, "value_batch_size", 16.0, "None or an integer >= 1"),
    (reinforce, "value_batch_size", 0, "None or an integer >= 1"),
    (reinforce, "n_value_epochs", "5", "an integer >= 1"),
    (reinforce, "baseline", "Mean", "one of ('none', 'mean', 'value')"),
    (reinforce, "baseline", None, "one of ('none', 'mean', 'value')"),
    (reinforce, "baseline_decay", 1.0, "a float in [0, 1)"),
    (reinforce, "ent_coef", INF, "a finite float"),
    (reinforce, "max_grad_norm", NAN, "None, a float > 0 or inf"),
    (reinforce, "max_grad_norm", 0.0, "None, a float > 0 or inf"),
    (reinforce, "reward_to_go", "False", "True or False"),
    (reinforce, "normalize_advantage", 1, "True or False"),
    (reinforce, "verbose", "1", "an integer >= 0"),
    (reinforce, "seed", -1, "None or an integer in [0, 4294967295]"),
    (reinforce, "seed", 1.5, "None or an integer in [0, 4294967295]"),
    (reinforce, "stats_window_size", 0, "an integer >= 1"),
    (reinforce, "policy_kwargs", "dict(net_arch=[16])", "None or a dict"),
    # FQI
    (fqi, "train_freq", 0, "an integer >= 1 or a tuple (integer >= 1, 'step' or 'episode')"),
    (fqi, "train_freq", -5, "an integer >= 1 or a tuple"),
    (fqi, "train_freq", 100.0, "an integer >= 1 or a tuple"),
    (fqi, "train_freq", (0, "step"), "an integer >= 1 or a tuple"),
    (fqi, "train_freq", (10, "steps"), "'step' or 'episode'"),
    (fqi, "gamma", "0.99", FLOAT_01),
    (fqi, "learning_rate", INF, LR),
    (fqi, "learning_rate", NAN, LR),
    (fqi, "exploration_fraction", "0.1", FLOAT_01),
    (fqi, "exploration_initial_eps", NAN, FLOAT_01),
    (fqi, "exploration_final_eps", -0.1, FLOAT_01),
    (fqi, "batch_size", 32.5, "an integer >= 1"),
    (fqi, "buffer_size", 1e5, "an integer >= 1"),
    (fqi, "learning_starts", -1, "an integer >= 0"),
    (fqi, "gradient_steps", None, "an integer >= 1"),
    (fqi, "n_iterations", True, "an integer >= 1"),
    (fqi, "target_batch_size", 0, "an integer >= 1"),
    (fqi, "loss", "L2", "one of ('huber', 'mse')"),
    (fqi, "max_grad_norm", -1.0, "a float > 0 or inf"),
    (fqi, "double_q", "yes", "True or False"),
    (fqi, "iterate_averaging", 1.0, "a float in [0, 1)"),
    (fqi, "iterate_averaging", -0.5, "a float in [0, 1)"),
    (fqi, "dataset", "cartpole", "a Minari dataset id '(namespace/)name-vN'"),
    (fqi, "dataset", "test/cartpole", "a Minari dataset id '(namespace/)name-vN'"),
    (fqi, "dataset", 3, "a ReplayBuffer, the path of a saved one (.pkl)"),
    (fqi, "collection_policy", "greedy", "one of ('epsilon_greedy', 'random')"),
    (fqi, "action_noise", "ou", "None or a SB3 ActionNoise"),
    (fqi, "replay_buffer_class", "ReplayBuffer", "None or a subclass of SB3's ReplayBuffer"),
    (fqi, "tensorboard_log", 3, "None or a folder path"),
    (fqi_policy, "n_critics", 0, "an integer >= 1"),
    (fqi_cem, "n_critics", 2.0, "an integer >= 1"),
    (fqi_cem, "cem_population", 1, "an integer >= 2"),
    (fqi_cem, "cem_population", 8.0, "an integer >= 2"),
    (fqi_cem, "cem_iterations", 0, "an integer >= 1"),
    (fqi_cem, "cem_elite_frac", 0.0, "a float in (0, 1]"),
    (fqi_cem, "cem_elite_frac", NAN, "a float in (0, 1]"),
    (fqi_cem, "cem_initial_std", INF, "a finite float > 0"),
    # the tabular methods
    (tabular_initial_q, "initial_q", NAN, "a finite float"),
    (tabular_initial_q, "initial_q", -INF, "a finite float"),
    (tabular_initial_q, "initial_q", "0", "a finite float"),
    (qlearning, "gamma", "0.9", FLOAT_01),
    (qlearning, "learning_rate", NAN, LR),
    (sarsa, "exploration_initial_eps", 1.5, "a probability in [0, 1]"),
    (sarsa, "exploration_final_eps", "0.05", "a probability in [0, 1]"),
    (expected_sarsa, "exploration_fraction", -0.5, FLOAT_01),
    (expected_sarsa, "learning_rate", -0.1, LR),
    (expected_sarsa, "seed", "0", "None or an integer in [0, 4294967295]"),
    # Fitted Q Evaluation
    (fqe, "gamma", "0.99", "a discount factor in [0, 1]"),
    (fqe, "learning_rate", INF, "a finite float > 0"),
    (fqe, "loss", "l1", "one of ('mse', 'huber')"),
    (fqe, "epsilon", 1.5, "a probability in [0, 1]"),
    (fqe, "n_action_samples", -1, "an integer >= 0"),
    (fqe, "batch_size", 2.5, "an integer >= 1"),
    (fqe, "target_batch_size", 0, "an integer >= 1"),
    (fqe, "seed", -3, "None or an integer in [0, 4294967295]"),
    (fqe, "net_arch", [0], "None or a list of integers >= 1"),
    (fqe, "deterministic", "no", "True or False"),
    (fqe, "n_critics", 0, "an integer >= 1"),
    (fqe, "n_critics", 1.5, "an integer >= 1"),
    # the callbacks
    (solved, "threshold", NAN, "None or a finite number"),
    (solved, "threshold", INF, "None or a finite number"),
    (solved, "eval_freq", 0, "an integer >= 1"),
    (solved, "n_eval_episodes", 2.5, "an integer >= 1"),
    (solved, "stop_training", "yes", "True or False"),
    (q_bias, "gamma", "0.9", "None or a float in [0, 1]"),
    (q_bias, "gamma", 1.5, "None or a float in [0, 1]"),
    (q_bias, "eval_freq", True, "an integer >= 1"),
    (q_bias, "deterministic", None, "True or False"),
    (q_bias, "bootstrap_truncated", "no", "True or False"),
    (recorder, "dataset_id", "cartpole", "a Minari dataset id '(namespace/)name-vN'"),
    (recorder, "dataset_id", "test/cartpole", "a Minari dataset id '(namespace/)name-vN'"),
    (recorder, "flush_every", 0, "an integer >= 1"),
    (recorder, "flush_every", 10.5, "an integer >= 1"),
    (recorder, "jpeg_encoding", "no", "True or False"),
    (recorder, "description", 3, "None or a string"),
    (recorder, "verbose", -1, "an integer >= 0"),
    # the wrappers
    (discretize, "n_bins", 1, "an integer >= 2"),
    (discretize, "n_bins", 2.5, "an integer >= 2"),
    (discretize, "n_bins", "5", "an integer >= 2"),
    (discretize, "n_bins", True, "an integer >= 2"),
    (discretize, "actions", [0.5], "a list of at least 2 points"),
    # recording a dataset
    (collect, "dataset_id", "cartpole", "a Minari dataset id '(namespace/)name-vN'"),
    (collect, "n_steps", 10.5, "an integer >= 1"),
    (collect, "epsilon", NAN, FLOAT_01),
]


def _case_id(build: Callable[..., Any], name: str, value: Any) -> str:
    return f"{build.__name__}-{name}={value!r}"


CASES = [pytest.param(build, name, value, accepted, id=_case_id(build, name, value)) for build, name, value, accepted in TABLE]


def test_iterate_averaging_with_reset_each_iteration() -> None:
    with pytest.raises(ValueError, match=r"Invalid iterate_averaging=0.5: expected 0 with reset_each_iteration=True"):
        fqi(iterate_averaging=0.5, reset_each_iteration=True)


def test_table_size() -> None:
    assert len(CASES) >= 40
    assert len({case.id for case in CASES}) == len(CASES), "two cases with the same id"


@pytest.mark.parametrize("build, name, value, accepted", CASES)
def test_bad_input(build: Callable[..., Any], name: str, value: Any, accepted: str) -> None:
    """A ``ValueError`` from the constructor: ``Invalid NAME=repr(VALUE): expected ACCEPTED``."""
    with pytest.raises(ValueError) as excinfo:
        build(**{name: value})
    message = str(excinfo.value)
    assert message.startswith(f"Invalid {name}={value!r}: expected "), message
    assert accepted in message, message


# ---- a saved replay buffer whose arrays do not match its spaces -----------------------------------------------------


def _edited_pickle(tmp_path: Path, field: str, array: np.ndarray) -> str:
    """The hand-made buffer, one array replaced (as an edited or foreign pickle would hold), saved as a ``.pkl``."""
    buffer = hand_made_buffer(DISCRETE_3)
    setattr(buffer, field, array)
    path = str(tmp_path / "buffer.pkl")
    save_to_pkl(path, buffer)
    return path


EDITED_ARRAYS = [
    (np.zeros((6, 1, 3), dtype=np.float32), "observations of shape (6, 1, 3), expected an array of shape (6, 1, 2)"),
    (np.zeros((5, 1, 2), dtype=np.float32), "next_observations of shape (5, 1, 2)"),
    (np.zeros((6, 1, 2), dtype=np.int64), "actions of shape (6, 1, 2), expected an array of shape (6, 1, 1)"),
    (np.zeros(6, dtype=np.float32), "rewards of shape (6,), expected an array of shape (6, 1)"),
    (None, "dones a NoneType"),
]


@pytest.mark.parametrize(
    "field, array, expected",
    [pytest.param(expected.split()[0], array, expected, id=expected.split()[0]) for array, expected in EDITED_ARRAYS],
)
def test_pickled_buffer_that_does_not_match_its_spaces(tmp_path: Path, field: str, array: Any, expected: str) -> None:
    """Refused when loaded, naming the array, instead of an index or shape error in the first gradient step."""
    path = _edited_pickle(tmp_path, field, array)
    with pytest.raises(ValueError, match="does not match its spaces") as excinfo:
        load_dataset(path, OBS_SPACE_2D, DISCRETE_3, allow_pickle=True)
    assert expected in str(excinfo.value)
    # from FQI's constructor too, before any training step
    with pytest.raises(ValueError, match="does not match its spaces"):
        hand_made_fqi(DISCRETE_3, dataset=path, allow_pickle=True)


def test_buffer_position_out_of_range() -> None:
    buffer = hand_made_buffer(DISCRETE_3)
    buffer.pos = 7
    with pytest.raises(ValueError, match=r"pos=7: expected an integer in \[0, 6\]"):
        load_dataset(buffer, OBS_SPACE_2D, DISCRETE_3)


# ---- unsupported spaces: a ValueError and an AssertionError, as SB3's --------------------------------------------

BOX_OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
TUPLE = spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)])
UNSUPPORTED: list[Any] = [
    pytest.param(lambda: REINFORCE("MlpPolicy", SpaceEnv(BOX_OBS, TUPLE), device="cpu"), "Tuple", id="REINFORCE-Tuple"),
    pytest.param(
        lambda: FQI("MlpPolicy", SpaceEnv(BOX_OBS, spaces.MultiBinary(3)), device="cpu"), "MultiBinary", id="FQI-MultiBinary"
    ),
    *[
        pytest.param(lambda algo=algo: algo("TabularPolicy", "CartPole-v1"), "Box", id=f"{algo.__name__}-CartPole")
        for algo in (QLearning, SARSA, ExpectedSARSA)
    ],
    pytest.param(lambda: TabularPolicy(BOX_OBS, spaces.Discrete(2)), "Box", id="TabularPolicy-Box"),
    pytest.param(lambda: OneHotObservation(gym.make("CartPole-v1")), "Box", id="OneHotObservation-CartPole"),
    pytest.param(lambda: DiscretizeAction(gym.make("CartPole-v1")), "Discrete", id="DiscretizeAction-CartPole"),
    pytest.param(
        lambda: FQE(make_model(REINFORCE, SpaceEnv(BOX_OBS, spaces.MultiDiscrete([2, 3]))), hand_made_buffer(DISCRETE_3)),
        "MultiDiscrete",
        id="FQE-MultiDiscrete",
    ),
]


@pytest.mark.parametrize("build, space_name", UNSUPPORTED)
def test_unsupported_space_is_an_assertion_error(build: Callable[[], Any], space_name: str) -> None:
    """Code written for SB3 catches ``AssertionError`` for unsupported spaces; ours catches ``ValueError``: both work."""
    with pytest.raises(AssertionError) as excinfo:
        build()
    # the same error is a ValueError, as every bad input
    assert type(excinfo.value) is UnsupportedSpaceError and isinstance(excinfo.value, ValueError)
    assert space_name in str(excinfo.value)


def test_the_sb3_way_of_catching() -> None:
    """As a user of SB3 would write it: ``except AssertionError`` around the constructor."""
    caught: list[BaseException] = []
    try:
        REINFORCE("MlpPolicy", SpaceEnv(BOX_OBS, TUPLE), device="cpu")
    except AssertionError as error:
        caught.append(error)
    assert len(caught) == 1 and "supported action spaces" in str(caught[0])
    # exported by the package
    assert sb3_course.UnsupportedSpaceError is UnsupportedSpaceError
