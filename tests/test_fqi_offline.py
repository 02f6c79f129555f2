"""
FQI fully offline: ``dataset=`` a ReplayBuffer, a saved ``.pkl`` buffer or a local Minari dataset recorded by
``sb3_course.offline.collect.collect_dataset``. The training env is never stepped; one timestep is one gradient step
(for the callbacks too). The dataset of a saved model comes back with it. Minari datasets live in a temporary
``MINARI_DATASETS_PATH``.
"""

import itertools
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers.callbacks import StopAfter
from helpers.envs import CountSteps
from helpers.identity import identity_env, identity_fqi
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_course import FQI
from sb3_course.offline.collect import collect_dataset
from sb3_course.offline.datasets import load_dataset, minari_to_replay_buffer

N_CARTPOLE = 300
N_PENDULUM = 250


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """A private MINARI_DATASETS_PATH with a random CartPole and a random Pendulum dataset, for the module."""
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        collect_dataset("CartPole-v1", "test/cartpole-random-v0", N_CARTPOLE, seed=0)
        collect_dataset("Pendulum-v1", "test/pendulum-random-v0", N_PENDULUM, seed=0)
        yield root


@pytest.fixture
def minari_env(minari_root, monkeypatch) -> Path:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_root))
    return minari_root


def offline(env: gym.Env | Any, dataset: Any, **kwargs: Any) -> FQI:
    params: dict[str, Any] = dict(
        n_iterations=1, gradient_steps=20, batch_size=32, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0
    )
    params.update(kwargs)
    return FQI("MlpPolicy", env, dataset=dataset, **params)


def random_buffer(env_fn, n: int, n_envs: int = 1, **kwargs: Any) -> ReplayBuffer:
    """A dataset of n transitions collected by uniform random actions (an online FQI that never trains)."""
    model = FQI(
        "MultiInputPolicy" if kwargs.pop("dict_obs", False) else "MlpPolicy",
        make_vec_env(env_fn, n_envs=n_envs, seed=0),
        collection_policy="random",
        buffer_size=n,
        train_freq=n,
        n_iterations=1,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[8]),
        device="cpu",
        seed=0,
        **kwargs,
    )
    model.learn(n)
    assert model.replay_buffer.full
    return model.replay_buffer


@pytest.mark.parametrize("source", ["minari", "pkl", "buffer"])
def test_offline_never_steps_the_env(minari_env: Path, tmp_path: Path, source: str) -> None:
    if source == "minari":
        dataset: Any = "test/cartpole-random-v0"
    else:
        buffer = random_buffer("CartPole-v1", N_CARTPOLE)
        dataset = buffer
        if source == "pkl":
            with open(tmp_path / "dataset.pkl", "wb") as file:
                pickle.dump(buffer, file)
            dataset = str(tmp_path / "dataset.pkl")
    env = CountSteps(gym.make("CartPole-v1"))
    model = offline(env, dataset, allow_pickle=True)
    assert model.replay_buffer.size() == N_CARTPOLE
    model.learn(500)
    assert env.n_steps == 0
    # one timestep is one gradient step: 25 iterations of 20 steps
    assert model.num_timesteps == model._n_updates == 500
    assert model._n_iterations == 25
    for key in ("train/loss", "train/q_mean", "train/target_mean", "train/n_iterations"):
        assert np.isfinite(model.logger.name_to_value[key]), key


def test_last_iteration_is_cut_to_the_budget():
    model = offline(CountSteps(IdentityEnv(4)), random_buffer(lambda: IdentityEnv(4), 100))
    model.learn(50)
    assert model.num_timesteps == model._n_updates == 50
    assert model._n_iterations == 3  # 20 + 20 + 10
    model.learn(30, reset_num_timesteps=False)
    assert model.num_timesteps == 80
    assert model._n_iterations == 5


@pytest.mark.parametrize("n_envs", [1, 2])
def test_offline_identity(n_envs):
    """From 400 uniformly random transitions of IdentityEnv(4) only, the greedy policy reaches 90% of the maximum."""
    dataset = random_buffer(lambda: IdentityEnv(4), 400, n_envs=n_envs)
    env = CountSteps(IdentityEnv(4))
    model = offline(
        env, dataset, gamma=0.5, learning_rate=1e-2, n_iterations=1, gradient_steps=20, policy_kwargs=dict(net_arch=[32])
    )
    model.learn(400)
    assert env.n_steps == 0
    evaluate_policy(model, IdentityEnv(4), n_eval_episodes=3, reward_threshold=90, warn=False)


def test_offline_dict_observations():
    obs_space = spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(3)})

    class DictEnv(gym.Env):
        observation_space = obs_space
        action_space = spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return obs_space.sample(), {}

        def step(self, action):
            return obs_space.sample(), float(action), False, False, {}

    dataset = random_buffer(lambda: gym.wrappers.TimeLimit(DictEnv(), 10), 60, dict_obs=True)
    assert isinstance(dataset, DictReplayBuffer)
    env = CountSteps(DictEnv())
    model = FQI("MultiInputPolicy", env, dataset=dataset, n_iterations=1, gradient_steps=5, batch_size=8, device="cpu")
    model.learn(10)
    assert env.n_steps == 0 and model._n_updates == 10
    assert np.isfinite(model.logger.name_to_value["train/target_mean"])


@pytest.mark.parametrize("stop_at", [1, 7, 20, 33])
def test_callback_stops_offline_training_at_once(stop_at):
    model = offline(CountSteps(IdentityEnv(4)), random_buffer(lambda: IdentityEnv(4), 100))
    callback = StopAfter(stop_at)
    model.learn(10_000, callback=callback)
    assert callback.n_calls == stop_at
    assert callback.calls_after_stop == 0
    assert model.num_timesteps == model._n_updates == stop_at


def test_hooks_offline() -> None:
    events: list[str] = []

    class Hooks(BaseCallback):
        def _on_training_start(self) -> None:
            events.append("start")

        def _on_step(self) -> bool:
            events.append("step")
            return True

        def _on_training_end(self) -> None:
            events.append("end")

    model = offline(CountSteps(IdentityEnv(4)), random_buffer(lambda: IdentityEnv(4), 100))
    model.learn(45, callback=Hooks())
    assert events == ["start", *["step"] * 45, "end"]


def test_eval_and_checkpoint_callbacks_offline(minari_env, tmp_path):
    """eval_freq and save_freq count gradient steps; evaluation episodes step the eval env, never the training env."""
    env = CountSteps(gym.make("CartPole-v1"))
    eval_env = CountSteps(gym.make("CartPole-v1"))
    eval_callback = EvalCallback(
        eval_env,
        eval_freq=20,
        n_eval_episodes=2,
        log_path=str(tmp_path / "eval"),
        best_model_save_path=str(tmp_path),
        warn=False,
    )
    checkpoint = CheckpointCallback(save_freq=25, save_path=str(tmp_path / "checkpoints"), name_prefix="fqi")
    model = offline(env, "test/cartpole-random-v0", gradient_steps=10)
    model.learn(60, callback=CallbackList([eval_callback, checkpoint]))
    evaluations = np.load(tmp_path / "eval" / "evaluations.npz")
    np.testing.assert_array_equal(evaluations["timesteps"], [20, 40, 60])
    assert evaluations["results"].shape == (3, 2)
    assert eval_env.n_steps > 0 and env.n_steps == 0
    assert (tmp_path / "best_model.zip").is_file()
    assert sorted(path.name for path in (tmp_path / "checkpoints").iterdir()) == ["fqi_25_steps.zip", "fqi_50_steps.zip"]
    checkpointed = FQI.load(tmp_path / "checkpoints" / "fqi_50_steps.zip", device="cpu")
    assert checkpointed.num_timesteps == 50
    assert checkpointed.dataset == "test/cartpole-random-v0"


# ---- datasets -------------------------------------------------------------------------------------------------------


def test_minari_dataset_matches_the_recording(minari_env):
    import minari

    dataset = minari.load_dataset("test/cartpole-random-v0")
    env = gym.make("CartPole-v1")
    buffer = minari_to_replay_buffer("test/cartpole-random-v0", env.observation_space, env.action_space)
    episodes = list(dataset.iterate_episodes())
    assert dataset.total_steps == N_CARTPOLE
    assert buffer.size() == buffer.buffer_size == N_CARTPOLE and buffer.full and buffer.n_envs == 1
    np.testing.assert_array_equal(buffer.dones[:, 0], np.concatenate([e.terminations for e in episodes]))
    np.testing.assert_array_equal(buffer.timeouts[:, 0], np.concatenate([e.truncations for e in episodes]))
    np.testing.assert_array_equal(buffer.rewards[:, 0], np.concatenate([e.rewards for e in episodes]))
    np.testing.assert_array_equal(buffer.actions[:, 0, 0], np.concatenate([e.actions for e in episodes]))
    np.testing.assert_array_equal(buffer.observations[:, 0], np.concatenate([e.observations[:-1] for e in episodes]))
    np.testing.assert_array_equal(buffer.next_observations[:, 0], np.concatenate([e.observations[1:] for e in episodes]))
    # within an episode s'_t = s_{t+1}; episodes end with a termination, the last (cut) one with a truncation
    starts = np.cumsum([0, *[len(e) for e in episodes]])
    for start, end in itertools.pairwise(starts):
        np.testing.assert_array_equal(buffer.next_observations[start : end - 1, 0], buffer.observations[start + 1 : end, 0])
        assert buffer.dones[start : end - 1].sum() == 0 and buffer.timeouts[start : end - 1].sum() == 0
    # every episode but the last terminated; the last one either terminated too or was cut by the end of the recording
    last_cut = bool(buffer.timeouts[-1, 0])
    assert buffer.dones[:, 0].sum() == len(episodes) - last_cut
    assert buffer.dones[-1, 0] == (not last_cut) and buffer.timeouts[:, 0].sum() == last_cut
    # FQI's mask: the random CartPole episodes terminate, the last one bootstraps
    model = offline(env, "test/cartpole-random-v0")
    np.testing.assert_array_equal(model.transitions().terminated, buffer.dones[:, 0])


def test_minari_box_actions_are_scaled(minari_env):
    import minari

    dataset = minari.load_dataset("test/pendulum-random-v0")
    env = gym.make("Pendulum-v1")
    raw = np.concatenate([episode.actions for episode in dataset.iterate_episodes()])
    assert np.abs(raw).max() > 1.0  # Pendulum's torque is in [-2, 2]
    model = offline(CountSteps(env), "test/pendulum-random-v0", policy_kwargs=dict(net_arch=[16], cem_population=16))
    buffer = model.replay_buffer
    assert buffer.size() == N_PENDULUM
    np.testing.assert_allclose(buffer.actions[:, 0], raw / 2.0, rtol=1e-5, atol=1e-6)
    assert np.abs(buffer.actions).max() <= 1.0
    # 200-step episodes, cut by the TimeLimit: truncations, no termination
    assert buffer.dones.sum() == 0 and buffer.timeouts.sum() == 2
    model.learn(20)
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert env.action_space.contains(action)


def test_dataset_spaces_must_match(minari_env, tmp_path):
    cartpole = gym.make("CartPole-v1")
    buffer = random_buffer(lambda: IdentityEnv(4), 50)
    with open(tmp_path / "identity.pkl", "wb") as file:
        pickle.dump(buffer, file)
    for dataset in (buffer, str(tmp_path / "identity.pkl")):
        with pytest.raises(ValueError, match="observation space"):
            offline(cartpole, dataset, allow_pickle=True)
    with pytest.raises(ValueError, match="observation space"):
        offline(IdentityEnv(4), "test/cartpole-random-v0")
    # same observations, other actions
    acrobot_like = gym.make("CartPole-v1")
    acrobot_like.action_space = spaces.Discrete(3)
    with pytest.raises(ValueError, match="action space"):
        offline(acrobot_like, "test/cartpole-random-v0")
    with pytest.raises(ValueError, match="action space"):
        load_dataset(random_buffer("CartPole-v1", 20), cartpole.observation_space, spaces.Discrete(3))


def test_missing_minari_dataset(minari_env):
    with pytest.raises(ValueError, match="test/nosuch-v0") as excinfo:
        offline(gym.make("CartPole-v1"), "test/nosuch-v0")
    message = str(excinfo.value)
    assert "test/cartpole-random-v0" in message and "test/pendulum-random-v0" in message
    assert str(minari_env) in message


def test_bad_pkl_files(tmp_path):
    env = gym.make("CartPole-v1")
    (tmp_path / "corrupt.pkl").write_bytes(b"this is not a pickle")
    with pytest.raises(ValueError, match=r"Could not read .*corrupt\.pkl"):
        offline(env, str(tmp_path / "corrupt.pkl"), allow_pickle=True)
    with pytest.raises(ValueError, match=r"missing\.pkl"):
        offline(env, str(tmp_path / "missing.pkl"))
    with open(tmp_path / "other.pkl", "wb") as file:
        pickle.dump({"not": "a buffer"}, file)
    with pytest.raises(ValueError, match="ReplayBuffer"):
        offline(env, str(tmp_path / "other.pkl"), allow_pickle=True)


def test_unusable_buffers():
    env = gym.make("CartPole-v1")
    with pytest.raises(ValueError, match="no transition"):
        offline(env, ReplayBuffer(10, env.observation_space, env.action_space))
    compact = ReplayBuffer(
        10, env.observation_space, env.action_space, optimize_memory_usage=True, handle_timeout_termination=False
    )
    obs = np.zeros((1, 4), dtype=np.float32)
    compact.add(obs, obs, np.array([[0]]), np.array([1.0]), np.array([False]), [{}])
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        offline(env, compact)


def test_collect_dataset_arguments(minari_env):
    with pytest.raises(ValueError, match="n_steps"):
        collect_dataset("CartPole-v1", "test/bad-v0", 0)
    with pytest.raises(ValueError, match="epsilon"):
        collect_dataset("CartPole-v1", "test/bad-v0", 10, epsilon=1.5)
    with pytest.raises(ValueError, match="already exists"):
        collect_dataset("CartPole-v1", "test/cartpole-random-v0", 10)


def test_collect_dataset_with_a_model(minari_env):
    """A model's greedy actions are recorded (epsilon 0), with the model's name in the metadata."""
    import minari

    model = offline(gym.make("CartPole-v1"), "test/cartpole-random-v0")
    model.learn(40)
    collect_dataset("CartPole-v1", "test/fqi-greedy-v0", 60, model=model, seed=1)
    dataset = minari.load_dataset("test/fqi-greedy-v0")
    assert dataset.total_steps == 60
    assert dataset.storage.metadata["algorithm_name"] == "FQI"
    for episode in dataset.iterate_episodes():
        greedy, _ = model.predict(episode.observations[:-1], deterministic=True)
        np.testing.assert_array_equal(episode.actions, greedy)


def test_learning_rate_schedule_offline():
    """Offline progress is gradient steps over the budget: a linear schedule decays to its final value."""
    model = offline(IdentityEnv(4), random_buffer(lambda: IdentityEnv(4), 100), learning_rate=lambda progress: 1e-2 * progress)
    model.learn(100)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-2 * (1 - 80 / 100))
    assert model.logger.name_to_value["train/learning_rate"] == pytest.approx(2e-3)


# ---- saving and loading a model trained offline --------------------------------------------------------------------


def collected_buffer(kind: str, n: int = 200) -> ReplayBuffer:
    model = identity_fqi(kind, buffer_size=n, collection_policy="random", seed=5)
    model.learn(n)
    assert model.replay_buffer.full
    return model.replay_buffer


def test_offline_pkl_dataset_survives(tmp_path):
    """A .pkl dataset path is saved with the model; the loaded model, given it again, reads it at the next learn()."""
    online = identity_fqi("discrete", buffer_size=200, collection_policy="random")
    online.learn(200)
    online.save_replay_buffer(tmp_path / "dataset.pkl")
    dataset = str(tmp_path / "dataset.pkl")
    model = identity_fqi("discrete", env=CountSteps(identity_env("discrete", 20)), dataset=dataset, allow_pickle=True)
    assert model.replay_buffer.size() == 200
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    with zipfile.ZipFile(tmp_path / "offline.zip") as archive:
        assert json.loads(archive.read("data"))["dataset"] == dataset

    env = CountSteps(identity_env("discrete", 20))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu", dataset=dataset, allow_pickle=True)
    assert loaded.dataset == dataset
    assert loaded.replay_buffer.buffer_size == 1  # not loaded until it trains
    loaded.learn(14, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer.size() == 200
    np.testing.assert_array_equal(loaded.replay_buffer.observations, online.replay_buffer.observations)
    assert loaded.num_timesteps == 28
    assert loaded._n_iterations == 4


def test_offline_minari_dataset_survives(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    from sb3_course.offline.collect import collect_dataset

    collect_dataset("CartPole-v1", "test/saveload-v0", 150, seed=0)
    kwargs: dict[str, Any] = dict(dataset="test/saveload-v0", n_iterations=1, gradient_steps=10, batch_size=16)
    model = FQI("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0, **kwargs)
    assert model.replay_buffer.size() == 150
    model.learn(20)
    model.save(tmp_path / "offline.zip")
    env = CountSteps(gym.make("CartPole-v1"))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu", dataset="test/saveload-v0")
    assert loaded.dataset == "test/saveload-v0"
    assert (loaded.n_iterations, loaded.gradient_steps, loaded.batch_size) == (1, 10, 16)
    loaded.learn(20, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer.size() == 150
    assert loaded.num_timesteps == 40


def test_offline_buffer_object_given_again_at_load(tmp_path):
    """A ReplayBuffer object is not saved with the model; FQI.load(..., dataset=buffer) gives it back."""
    dataset = collected_buffer("discrete")
    model = identity_fqi("discrete", dataset=dataset)
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    with zipfile.ZipFile(tmp_path / "offline.zip") as archive:
        assert "dataset" not in json.loads(archive.read("data"))
    env = CountSteps(identity_env("discrete", 20))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu", dataset=dataset)
    loaded.learn(14, reset_num_timesteps=False)
    assert env.n_steps == 0
    assert loaded.replay_buffer is dataset


def test_offline_buffer_object_not_given_back(tmp_path):
    """
    A model trained offline on a ReplayBuffer object, saved, loaded without it: learn() must not silently switch to
    online training on a 1-transition buffer (the offline constructor saved buffer_size=1) and step the env;
    it should raise a ValueError that says to pass the dataset again.
    """
    model = identity_fqi("discrete", dataset=collected_buffer("discrete"))
    model.learn(14)
    model.save(tmp_path / "offline.zip")
    env = CountSteps(identity_env("discrete", 20))
    loaded = FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
    try:
        loaded.learn(14, reset_num_timesteps=False)
    except ValueError as error:
        assert "dataset" in str(error)
    assert env.n_steps == 0, f"the offline model stepped the env {env.n_steps} times, with a buffer of 1 transition"


def test_offline_observation_space_change_refused(tmp_path):
    """A saved model's dataset still has to match the env it is loaded with."""
    dataset = collected_buffer("discrete")
    model = identity_fqi("discrete", dataset=dataset)
    model.save(tmp_path / "offline.zip")
    env = gym.make("CartPole-v1")
    assert env.observation_space != spaces.Discrete(4)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        FQI.load(tmp_path / "offline.zip", env=env, device="cpu")
