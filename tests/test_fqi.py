"""
FQI online: smoke tests of every option, identity learning, determinism, the predict API, spaces, callbacks and
vectorized envs (SB3's test_run.py, test_identity.py, test_deterministic.py, test_predict.py, test_spaces.py,
test_callbacks.py and test_vec_envs.py, adapted).
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import CaptureWriter, StopAfter
from stable_baselines3 import DQN, PPO, TD3
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnMaxEpisodes,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecTransposeImage

from sb3_course import FQI
from sb3_course.fqi.collection import noisy_epsilon_greedy
from sb3_course.fqi.policies import CEMQPolicy, FQIPolicy

TINY: dict[str, Any] = dict(
    train_freq=100,
    n_iterations=2,
    gradient_steps=10,
    batch_size=32,
    buffer_size=1000,
    policy_kwargs=dict(net_arch=[16]),
    device="cpu",
    seed=0,
)
ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=50),
}
LOG_KEYS = ("train/loss", "train/q_mean", "train/target_mean", "train/n_iterations", "rollout/exploration_rate")


def tiny(**kwargs: Any) -> dict[str, Any]:
    return {**TINY, **kwargs}


def learn_logged(model: FQI, total_timesteps: int, callback: BaseCallback | None = None) -> dict[str, list[Any]]:
    recorder = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[recorder]))
    model.learn(total_timesteps, callback=callback, log_interval=1)
    model.logger.dump(model.num_timesteps)  # what was recorded after the last dump
    logged: dict[str, list[Any]] = {}
    for dump in recorder.dumps:
        for key, value in dump.items():
            logged.setdefault(key, []).append(value)
    return logged


def assert_logs(logged: dict[str, list[Any]]) -> None:
    for key in LOG_KEYS:
        assert key in logged, key
        assert all(np.isfinite(value) for value in logged[key]), key


class SpaceEnv(gym.Env):
    """Random observations, reward for a large first action coordinate; asserts every action is in the space."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, ep_length: int = 10):
        self.observation_space = observation_space
        self.action_space = action_space
        self.ep_length = ep_length
        self.t = 0
        self.n_steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(action), f"{action!r} is not in {self.action_space}"
        self.t += 1
        self.n_steps += 1
        reward = float(np.asarray(action, dtype=np.float64).ravel()[0])
        return self.observation_space.sample(), reward, self.t >= self.ep_length, False, {}


BOX_OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


# ---- smoke ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("loss", ["huber", "mse"])
@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("reset_each_iteration", [False, True])
def test_options(kind, loss, double_q, reset_each_iteration):
    n_envs = 2 if double_q else 1
    model = FQI(
        "MlpPolicy",
        make_vec_env(ENVS[kind], n_envs=n_envs, seed=0),
        **tiny(loss=loss, double_q=double_q, reset_each_iteration=reset_each_iteration, learning_starts=50),
    )
    assert isinstance(model.policy, FQIPolicy if kind == "discrete" else CEMQPolicy)
    logged = learn_logged(model, 300)
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() * n_envs == 300
    # 3 collection rounds of N=100 transitions, K=2 iterations of S=10 steps after each
    assert model._n_iterations == 3 * 2
    assert model._n_updates == 3 * 2 * 10
    assert_logs(logged)
    assert logged["train/n_iterations"][-1] == 6
    for param in model.policy.parameters():
        assert th.isfinite(param).all()


def collection_model(kind: str, tmp_path, as_path: bool):
    if kind == "discrete":
        model = DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=1)
    else:
        model = TD3("MlpPolicy", ENVS["box"](), buffer_size=100, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=1)
    if not as_path:
        return model, model
    model.save(tmp_path / "collector.zip")
    return str(tmp_path / "collector.zip"), model


class RecordActions(BaseCallback):
    """The action taken, and the observation it was taken in, at every env step."""

    def __init__(self) -> None:
        super().__init__()
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.greedy: list[np.ndarray] = []

    def _on_step(self) -> bool:
        # (the model's _last_obs is still the observation the action was taken in)
        self.obs.append(np.copy(self.model._last_obs))
        self.actions.append(np.copy(self.locals["actions"]))
        if isinstance(self.model.action_space, spaces.Discrete):
            self.greedy.append(self.model.predict(self.model._last_obs, deterministic=True)[0])
        return True


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("as_path", [False, True])
def test_collection_policy_saved_model(tmp_path, kind, as_path):
    """With exploration 0, the actions collected are the given model's greedy ones (not FQI's)."""
    collection_policy, collector = collection_model(kind, tmp_path, as_path)
    n_envs = 2 if as_path else 1
    model = FQI(
        "MlpPolicy",
        make_vec_env(ENVS[kind], n_envs=n_envs, seed=0),
        **tiny(collection_policy=collection_policy, exploration_initial_eps=0.0, exploration_final_eps=0.0, train_freq=50),
    )
    callback = RecordActions()
    assert_logs(learn_logged(model, 200, callback))
    if as_path:
        assert isinstance(model._collection_model, type(collector))
        collector = model._collection_model
    assert model._n_iterations == 4 * 2
    for obs, actions in zip(callback.obs, callback.actions, strict=True):
        np.testing.assert_allclose(actions, collector.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-6)


def test_collection_policy_ppo_zip(tmp_path):
    """A PPO (or A2C) .zip works as 'ppo:PATH'; the bare path is ambiguous (A2C and PPO share a policy): clear error."""
    ppo = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, policy_kwargs=dict(net_arch=[16]), device="cpu")
    ppo.save(tmp_path / "ppo.zip")
    model = FQI("MlpPolicy", "CartPole-v1", **tiny(collection_policy=f"ppo:{tmp_path / 'ppo.zip'}", exploration_final_eps=0.0))
    model.learn(100)
    assert model._n_iterations == 2
    assert isinstance(model._collection_model, PPO)
    ambiguous = FQI("MlpPolicy", "CartPole-v1", **tiny(collection_policy=str(tmp_path / "ppo.zip")))
    with pytest.raises(ValueError, match="ALGO:"):
        ambiguous.learn(100)
    with pytest.raises(ValueError, match="Unknown algorithm"):
        FQI("MlpPolicy", "CartPole-v1", **tiny(collection_policy=f"nosuch:{tmp_path / 'ppo.zip'}")).learn(100)


@pytest.mark.parametrize("kind", list(ENVS))
def test_collection_policy_epsilon_greedy_and_random(kind):
    """epsilon 0: epsilon_greedy collects FQI's own greedy actions; "random" does not, whatever epsilon."""
    for collection_policy in ("epsilon_greedy", "random"):
        model = FQI(
            "MlpPolicy",
            make_vec_env(ENVS[kind], n_envs=2, seed=0),
            **tiny(collection_policy=collection_policy, exploration_initial_eps=0.0, exploration_final_eps=0.0),
        )
        callback = RecordActions()
        model.learn(200, callback=callback)
        assert model._n_iterations == 4
        actions = np.concatenate(callback.actions)
        assert all(model.action_space.contains(action) for action in actions)
        if kind == "discrete":
            greedy = np.concatenate(callback.greedy)
            if collection_policy == "epsilon_greedy":
                np.testing.assert_array_equal(actions, greedy)
            else:
                assert (actions != greedy).mean() > 0.2
        elif collection_policy == "random":
            # uniform over [-2, 2]: spread over the whole box
            assert actions.min() < -1.5 and actions.max() > 1.5


class ConstantNoise(ActionNoise):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def __call__(self) -> np.ndarray:
        return np.array([self.value])


def test_action_noise_box():
    """Box actions: the greedy (CEM) action plus the noise, in the scaled space, clipped, as SB3's TD3 does."""
    model = FQI("MlpPolicy", ENVS["box"](), **tiny(exploration_initial_eps=0.0, exploration_final_eps=0.0))
    model.exploration_rate = 0.0
    observations = np.stack([model.observation_space.sample() for _ in range(3)])
    model.n_envs = 3
    greedy, _ = model.predict(observations, deterministic=True)
    for value in (0.3, -5.0):
        noisy = noisy_epsilon_greedy(model, observations, model.exploration_rate, model.policy, ConstantNoise(value))
        expected = model.policy.unscale_action(np.clip(model.policy.scale_action(greedy) + value, -1.0, 1.0))
        np.testing.assert_allclose(noisy, expected, atol=0.05)  # up to the CEM's own randomness
    assert np.allclose(noisy, model.action_space.low)  # -5 in the scaled space: clipped to the lowest torque


def test_action_noise_collects_through_the_zoo_noise():
    """The zoo's noise objects work: OU noise with epsilon 0 collects correlated, non-greedy actions within bounds."""
    env = ENVS["box"]()
    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(1), sigma=0.5 * np.ones(1))
    model = FQI("MlpPolicy", env, action_noise=noise, **tiny(exploration_initial_eps=0.0, exploration_final_eps=0.0))
    model.learn(200)
    actions = model.replay_buffer.actions[: model.replay_buffer.size(), 0, 0]
    assert np.all(np.abs(actions) <= 1.0)
    assert np.std(actions) > 0.05


def test_action_noise_needs_box():
    with pytest.raises(ValueError, match=r"Invalid action_noise=.*Box"):
        FQI("MlpPolicy", ENVS["discrete"](), action_noise=NormalActionNoise(np.zeros(1), np.ones(1)), **tiny())


def test_exploration_schedule():
    model = FQI("MlpPolicy", "CartPole-v1", **tiny(exploration_fraction=0.5, exploration_final_eps=0.1, train_freq=50))
    rates = []

    class Rates(BaseCallback):
        def _on_step(self) -> bool:
            rates.append(self.model.exploration_rate)
            return True

    model.learn(200, callback=Rates())
    # (recorded before the step's update: the first is the initial 0.0 attribute, then the schedule)
    assert rates[1] == pytest.approx(1.0 - 0.9 * (1 / 200) / 0.5)
    assert rates[-1] == pytest.approx(0.1)
    assert np.all(np.diff(rates[1:]) <= 1e-12)
    assert model.exploration_rate == pytest.approx(0.1)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(n_iterations=0), "n_iterations"),
        (dict(n_iterations=1.5), "n_iterations"),
        (dict(gradient_steps=0), "gradient_steps"),
        (dict(gradient_steps=-1), "gradient_steps"),
        (dict(batch_size=0), "batch_size"),
        (dict(loss="l1"), "loss"),
        (dict(gamma=2.0), "gamma"),
        (dict(gamma=-0.1), "gamma"),
        (dict(max_grad_norm=0.0), "max_grad_norm"),
        (dict(target_batch_size=0), "target_batch_size"),
        (dict(collection_policy="greedy"), "collection_policy"),
        (dict(collection_policy=3), "collection_policy"),
        (dict(exploration_fraction=2.0), "exploration_fraction"),
        (dict(exploration_initial_eps=-0.5), "exploration_initial_eps"),
        (dict(exploration_final_eps=1.5), "exploration_final_eps"),
        (dict(learning_rate=-1e-3), "learning_rate"),
    ],
)
def test_invalid_hyperparameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FQI("MlpPolicy", "CartPole-v1", **tiny(**kwargs))


@pytest.mark.parametrize(
    "policy_kwargs, name",
    [
        (dict(cem_population=1), "cem_population"),
        (dict(cem_iterations=0), "cem_iterations"),
        (dict(cem_elite_frac=0.0), "cem_elite_frac"),
        (dict(cem_elite_frac=1.5), "cem_elite_frac"),
        (dict(cem_initial_std=0.0), "cem_initial_std"),
    ],
)
def test_invalid_cem_parameters(policy_kwargs, name):
    with pytest.raises(ValueError, match=name):
        FQI("MlpPolicy", ENVS["box"](), **tiny(policy_kwargs=dict(net_arch=[16], **policy_kwargs)))


# ---- identity learning ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_identity_discrete(seed):
    """IdentityEnv(4) (100 steps, reward 1 per matching action) to 90% of the maximum, with bootstrapping (gamma 0.5)."""
    model = FQI(
        "MlpPolicy",
        IdentityEnv(4),
        **tiny(gamma=0.5, learning_rate=1e-2, exploration_fraction=0.5, policy_kwargs=dict(net_arch=[32]), seed=seed),
    )
    model.learn(500)
    evaluate_policy(model, IdentityEnv(4), n_eval_episodes=5, reward_threshold=90)


@pytest.mark.parametrize("seed", [0, 1])
def test_identity_box(seed):
    """IdentityEnvBox (reward 1 when |a - s| <= 0.1) to 90% of the maximum: the critic and CEM's argmax together."""
    model = FQI(
        "MlpPolicy",
        IdentityEnvBox(eps=0.1),
        **tiny(
            gamma=0.0, learning_rate=1e-2, n_iterations=1, gradient_steps=20, exploration_fraction=0.5, seed=seed,
            policy_kwargs=dict(net_arch=[32]),
        ),
    )  # fmt: skip
    model.learn(1000)
    evaluate_policy(model, IdentityEnvBox(eps=0.1), n_eval_episodes=5, reward_threshold=90)


def test_identity_untrained_fails():
    """The threshold can fail: an untrained model does not reach it."""
    model = FQI("MlpPolicy", IdentityEnv(4), **tiny())
    with pytest.raises(AssertionError):
        evaluate_policy(model, IdentityEnv(4), n_eval_episodes=5, reward_threshold=90)


# ---- determinism ----------------------------------------------------------------------------------------------------


class RecordSteps(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []

    def _on_step(self) -> bool:
        self.actions.append(np.copy(self.locals["actions"]))
        self.rewards.append(np.copy(self.locals["rewards"]))
        return True


def seeded_run(kind: str, n_envs: int, seed: int):
    env = make_vec_env(ENVS[kind], n_envs=n_envs)
    model = FQI("MlpPolicy", env, **tiny(seed=seed, double_q=True, exploration_fraction=0.5, train_freq=50))
    callback = RecordSteps()
    model.learn(150, callback=callback)
    obs = env.reset()
    predictions = [model.predict(obs, deterministic=deterministic)[0] for deterministic in (True, False)]
    params = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    return model, callback, params, predictions


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("n_envs", [1, 2])
def test_deterministic_training(kind, n_envs):
    model_1, callback_1, params_1, predictions_1 = seeded_run(kind, n_envs, 3)
    model_2, callback_2, params_2, predictions_2 = seeded_run(kind, n_envs, 3)
    assert model_1._n_updates > 0 and model_1.num_timesteps == model_2.num_timesteps
    assert len(callback_1.actions) == len(callback_2.actions) == 150 // n_envs
    for actions_1, actions_2 in zip(callback_1.actions, callback_2.actions, strict=True):
        np.testing.assert_array_equal(actions_1, actions_2)
    for rewards_1, rewards_2 in zip(callback_1.rewards, callback_2.rewards, strict=True):
        np.testing.assert_array_equal(rewards_1, rewards_2)
    for name in params_1:
        assert th.equal(params_1[name], params_2[name]), name
    for prediction_1, prediction_2 in zip(predictions_1, predictions_2, strict=True):
        np.testing.assert_array_equal(prediction_1, prediction_2)


@pytest.mark.parametrize("kind", list(ENVS))
def test_different_seeds_differ(kind):
    _, callback_1, params_1, _ = seeded_run(kind, 1, 3)
    _, callback_2, params_2, _ = seeded_run(kind, 1, 4)
    assert not np.array_equal(np.concatenate(callback_1.actions), np.concatenate(callback_2.actions))
    assert any(not th.equal(params_1[name], params_2[name]) for name in params_1)


# ---- predict --------------------------------------------------------------------------------------------------------

ACTION_SPACES = {
    "discrete": spaces.Discrete(3),
    "box32": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float32),
    "box64": spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float64),
    "box2d": spaces.Box(-0.5, 0.5, shape=(2, 2), dtype=np.float32),
}


@pytest.fixture(scope="module")
def trained_models() -> dict[str, FQI]:
    models = {}
    for name, action_space in ACTION_SPACES.items():
        model = FQI("MlpPolicy", SpaceEnv(BOX_OBS, action_space), **tiny(train_freq=30, gradient_steps=5, batch_size=8))
        model.learn(60)
        assert model._n_iterations == 4
        models[name] = model
    return models


def assert_valid_action(action: Any, action_space: spaces.Space) -> None:
    assert isinstance(action, np.ndarray)
    assert action.shape == action_space.shape
    assert action_space.contains(action), f"{action!r} is not in {action_space}"
    if isinstance(action_space, spaces.Box):
        assert action.dtype == action_space.dtype
    else:
        assert np.issubdtype(action.dtype, np.integer)


@pytest.mark.parametrize("name", list(ACTION_SPACES))
@pytest.mark.parametrize("exploration_rate", [0.0, 0.5, 1.0])
def test_predict_single_and_batched(trained_models, name, exploration_rate):
    action_space = ACTION_SPACES[name]
    model = trained_models[name]
    model.exploration_rate = exploration_rate
    rng = np.random.default_rng(0)
    for deterministic in (True, False):
        for _ in range(5):
            obs = rng.uniform(-1, 1, size=3).astype(np.float32)
            action, state = model.predict(obs, deterministic=deterministic)
            assert state is None
            assert_valid_action(action, action_space)
        batch = rng.uniform(-1, 1, size=(6, 3)).astype(np.float32)
        actions, _ = model.predict(batch, deterministic=deterministic)
        assert isinstance(actions, np.ndarray) and actions.shape == (6, *action_space.shape)
        assert all(action_space.contains(action) for action in actions)
        if isinstance(action_space, spaces.Box):
            assert actions.dtype == action_space.dtype
        else:
            assert np.issubdtype(actions.dtype, np.integer)
    model.exploration_rate = 0.0


def test_deterministic_ignores_exploration(trained_models):
    model = trained_models["discrete"]
    obs = np.repeat(BOX_OBS.sample()[None], 64, axis=0)
    model.exploration_rate = 1.0
    greedy, _ = model.predict(obs, deterministic=True)
    assert (greedy == greedy[0]).all()
    assert greedy[0] == model.q_values(obs[:1]).argmax()
    explored, _ = model.predict(obs, deterministic=False)
    assert not (explored == explored[0]).all()
    model.exploration_rate = 0.0
    np.testing.assert_array_equal(model.predict(obs, deterministic=False)[0], greedy)


def test_q_values(trained_models):
    model = trained_models["discrete"]
    obs = np.stack([BOX_OBS.sample() for _ in range(5)])
    q_values = model.q_values(obs)
    assert isinstance(q_values, np.ndarray) and q_values.shape == (5, 3)
    np.testing.assert_array_equal(q_values.argmax(axis=1), model.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="Discrete"):
        trained_models["box32"].q_values(obs)


def test_predict_vec_env_obs():
    model = FQI("MlpPolicy", "CartPole-v1", **tiny())
    env = model.get_env()
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and env.action_space.contains(action[0])
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == ()


# ---- spaces ---------------------------------------------------------------------------------------------------------

OBSERVATION_SPACES = [
    spaces.Discrete(5),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(4),
    spaces.Box(-1.0, 1.0, shape=(2, 3), dtype=np.float64),
    spaces.Dict({"vec": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), "disc": spaces.Discrete(3)}),
]


@pytest.mark.parametrize("obs_space", OBSERVATION_SPACES, ids=str)
@pytest.mark.parametrize("action_space", [spaces.Discrete(2), spaces.Box(-1.0, 1.0, shape=(2,))], ids=str)
def test_observation_spaces(obs_space, action_space):
    env = SpaceEnv(obs_space, action_space)
    policy = "MultiInputPolicy" if isinstance(obs_space, spaces.Dict) else "MlpPolicy"
    model = FQI(policy, env, **tiny(train_freq=40, gradient_steps=5, batch_size=8))
    model.learn(80)
    assert env.n_steps == 80
    assert model._n_iterations == 4
    assert np.isfinite(model.logger.name_to_value["train/loss"])
    obs = obs_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert action_space.contains(action)
    if isinstance(action_space, spaces.Discrete):
        assert model.q_values(obs).shape == (1, 2)


@pytest.mark.parametrize("action_space", [spaces.Discrete(2), spaces.Box(-1.0, 1.0, shape=(1,))], ids=str)
def test_image_observation(action_space):
    """CnnPolicy (DQN2013CNN, transposed by SB3) on tiny uint8 images; the regression trains the CNN."""
    obs_space = spaces.Box(0, 255, shape=(36, 36, 1), dtype=np.uint8)
    env = make_vec_env(lambda: SpaceEnv(obs_space, action_space, ep_length=5), n_envs=2)
    policy_kwargs: dict[str, Any] = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
    if isinstance(action_space, spaces.Box):
        policy_kwargs.update(cem_population=8, cem_iterations=2)
    model = FQI(
        "CnnPolicy", env, **tiny(train_freq=16, gradient_steps=2, batch_size=4, n_iterations=1, policy_kwargs=policy_kwargs)
    )
    assert isinstance(model.get_env(), VecTransposeImage)
    cnn = model.policy.q_net.features_extractor
    before = {name: tensor.clone() for name, tensor in cnn.state_dict().items()}
    model.learn(16)
    assert model._n_updates == 2
    assert any(not th.equal(before[name], tensor) for name, tensor in cnn.state_dict().items()), "the CNN never trained"


UNSUPPORTED_ACTION_SPACES = [
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(3),
    spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)]),
    spaces.Dict({"a": spaces.Discrete(2)}),
]


@pytest.mark.parametrize("action_space", UNSUPPORTED_ACTION_SPACES, ids=str)
def test_unsupported_action_space(action_space):
    with pytest.raises(ValueError, match="action space") as excinfo:
        FQI("MlpPolicy", SpaceEnv(BOX_OBS, action_space), **tiny())
    message = str(excinfo.value)
    assert str(action_space) in message
    assert "Discrete" in message.split("supported")[-1] and "Box" in message.split("supported")[-1]


def test_unsupported_observation_space():
    obs_space = spaces.Tuple([BOX_OBS, spaces.Discrete(2)])
    with pytest.raises(ValueError, match="observation space") as excinfo:
        FQI("MlpPolicy", SpaceEnv(obs_space, spaces.Discrete(2)), **tiny())
    for name in ("Tuple", "Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict"):
        assert name in str(excinfo.value)


# ---- callbacks ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("stop_at", [1, 7, 60])
def test_callback_stops_training_at_once(n_envs, stop_at):
    model = FQI("MlpPolicy", make_vec_env("CartPole-v1", n_envs=n_envs, seed=0), **tiny(train_freq=50))
    callback = StopAfter(stop_at)
    model.learn(10_000, callback=callback)
    assert callback.n_calls == stop_at
    assert callback.calls_after_stop == 0
    assert model.num_timesteps == n_envs * stop_at
    # rounds of 50 transitions: the interrupted round is not trained on
    assert model._n_iterations == 2 * (n_envs * stop_at // 50)


def test_standard_callbacks(tmp_path):
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=1)
    eval_callback = EvalCallback(
        eval_env,
        eval_freq=100,
        n_eval_episodes=2,
        log_path=str(tmp_path / "eval"),
        best_model_save_path=str(tmp_path),
        warn=False,
    )
    checkpoint = CheckpointCallback(save_freq=100, save_path=str(tmp_path / "checkpoints"), name_prefix="fqi")
    model = FQI("MlpPolicy", "CartPole-v1", **tiny())
    model.learn(300, callback=CallbackList([checkpoint, eval_callback]))
    evaluations = np.load(tmp_path / "eval" / "evaluations.npz")
    np.testing.assert_array_equal(evaluations["timesteps"], [100, 200, 300])
    assert (tmp_path / "best_model.zip").is_file()
    for steps in (100, 200, 300):
        assert (tmp_path / "checkpoints" / f"fqi_{steps}_steps.zip").is_file()
    loaded = FQI.load(tmp_path / "checkpoints" / "fqi_300_steps.zip", device="cpu", buffer_size=1)
    assert loaded.num_timesteps == 300

    # StopTrainingOnMaxEpisodes: stops at the step that ends the 2nd episode (about 20 steps of random CartPole)
    model = FQI("MlpPolicy", "CartPole-v1", **tiny())
    stop = StopTrainingOnMaxEpisodes(max_episodes=2)
    model.learn(10_000, callback=stop)
    assert stop.n_episodes == 2
    (first_episode,) = model.ep_info_buffer  # (SB3 stops before it records the episode the callback stopped at)
    assert first_episode["l"] < model.num_timesteps < 100


# ---- vectorized envs ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
@pytest.mark.parametrize("kind", list(ENVS))
def test_vec_env_train_freq(vec_env_cls, kind):
    """N = 7 transitions per round with 2 envs: ceil(7 / 2) = 4 steps, 8 transitions, per round."""
    vec_env_kwargs = dict(start_method="fork") if vec_env_cls is SubprocVecEnv else None
    env = make_vec_env(ENVS[kind], n_envs=2, seed=0, vec_env_cls=vec_env_cls, vec_env_kwargs=vec_env_kwargs)
    rounds: list[int] = []

    class Rounds(BaseCallback):
        def _on_rollout_end(self) -> None:
            rounds.append(self.model.num_timesteps)

        def _on_step(self) -> bool:
            return True

    model = FQI("MlpPolicy", env, **tiny(train_freq=7, n_iterations=1, gradient_steps=2, batch_size=4))
    assert model.train_freq.frequency == 4
    model.learn(40, callback=Rounds())
    env.close()
    assert rounds == [8, 16, 24, 32, 40]
    assert model._n_iterations == 5
    assert model.replay_buffer.size() == 20


class Counter(gym.Env):
    """Observation = step counter; terminates after `length` steps (or runs until a TimeLimit cuts it)."""

    observation_space = spaces.Box(0.0, 100.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, length: int | None):
        self.length = length
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        terminated = self.length is not None and self.t >= self.length
        return np.array([float(self.t)], dtype=np.float32), 1.0, terminated, False, {}


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_terminal_observations_stored(vec_env_cls):
    """At an episode's end the buffer's s' is the terminal observation (not the reset one); truncations are timeouts."""
    env_fns = [lambda: Counter(3), lambda: gym.wrappers.TimeLimit(Counter(None), max_episode_steps=4)]
    env = SubprocVecEnv(env_fns, start_method="fork") if vec_env_cls is SubprocVecEnv else DummyVecEnv(env_fns)
    model = FQI("MlpPolicy", env, **tiny(train_freq=24, n_iterations=1, gradient_steps=1))
    model.learn(24)
    env.close()
    buffer = model.replay_buffer
    size = buffer.size()
    assert size == 12
    obs, next_obs = buffer.observations[:size, :, 0], buffer.next_observations[:size, :, 0]
    np.testing.assert_array_equal(next_obs, obs + 1)
    np.testing.assert_array_equal(buffer.dones[:size, 0], (next_obs[:, 0] == 3).astype(np.float32))
    np.testing.assert_array_equal(buffer.dones[:size, 1], (next_obs[:, 1] == 4).astype(np.float32))
    assert buffer.timeouts[:size, 0].sum() == 0
    np.testing.assert_array_equal(buffer.timeouts[:size, 1], buffer.dones[:size, 1])
    data = model.transitions()
    assert data.terminated.sum() == 4  # env 0's 4 terminations; env 1's 3 truncations bootstrap


def test_her_replay_buffer_is_used_or_refused():
    """
    The docstring offers replay_buffer_class=HerReplayBuffer, but HER relabels goals only in its sample(), which FQI
    never calls (it regresses on the raw arrays): either refuse it with a ValueError naming replay_buffer_class, or
    regress on the relabelled transitions too.
    """
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.envs import BitFlippingEnv

    kwargs = tiny(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4), train_freq=40)
    try:
        model = FQI("MultiInputPolicy", BitFlippingEnv(n_bits=4), **kwargs)
    except ValueError as error:
        assert "replay_buffer_class" in str(error)
        return
    model.learn(40)
    assert len(model.transitions()) > 40, "FQI fitted the 40 collected transitions only: HER relabelled nothing"


# ---- NaN ------------------------------------------------------------------------------------------------------------


class NanAfterEnv(gym.Env):
    """Finite observations, then a NaN observation at step ``bad_step``."""

    def __init__(self, action_space: spaces.Space, bad_step: int = 1_000_000):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = action_space
        self.bad_step = bad_step
        self.n_steps = 0
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        self.n_steps += 1
        obs = np.full(2, float(np.asarray(action).ravel()[0]), dtype=np.float32)
        if self.n_steps == self.bad_step:
            obs[0] = np.nan
        return obs, 1.0, self.t >= 5, False, {}


@pytest.mark.parametrize("action_space", [spaces.Discrete(2), spaces.Box(-1.0, 1.0, shape=(1,))], ids=str)
def test_vec_check_nan(action_space):
    """Under VecCheckNan, finite input trains without error (our targets, CEM and regression stay finite)."""
    from stable_baselines3.common.vec_env import VecCheckNan

    env = VecCheckNan(DummyVecEnv([lambda: NanAfterEnv(action_space)]), raise_exception=True)
    model = FQI("MlpPolicy", env, **tiny(train_freq=20, gradient_steps=5, batch_size=8))
    model.learn(60)
    assert model._n_iterations == 6
    assert all(th.isfinite(param).all() for param in model.policy.parameters())
    bad = VecCheckNan(DummyVecEnv([lambda: NanAfterEnv(action_space, bad_step=7)]), raise_exception=True)
    model = FQI("MlpPolicy", bad, **tiny(train_freq=20, gradient_steps=5, batch_size=8))
    with pytest.raises(ValueError, match="nan"):
        model.learn(60)
    assert model.num_timesteps == 6
