"""
Our algorithms with several envs, adapted from SB3's tests/test_vec_envs.py: SubprocVecEnv gives the run DummyVecEnv
gives, VecNormalize; how REINFORCE collects whole episodes from a VecEnv (its EpisodeBuffer) and how FQI collects
rounds of N transitions.
"""

import warnings
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.algos import MODEL_LIST, TABULAR, TINY, make_model
from helpers.asserts import assert_finite_parameters
from helpers.callbacks import Recorder
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecFrameStack, VecNormalize

from sb3_course import FQI, REINFORCE
from sb3_course.common.episodes import Episode

ENVS = {
    "discrete": lambda: gym.make("CartPole-v1"),
    "box": lambda: gym.make("Pendulum-v1", max_episode_steps=50),
}


def fqi_kwargs(**kwargs: Any) -> dict[str, Any]:
    return {**TINY[FQI], **kwargs}


# ---- every algorithm ------------------------------------------------------------------------------------------------


class UpdateRecorder(BaseCallback):
    """REINFORCE: at every update, the steps used and pending."""

    model: REINFORCE

    def __init__(self) -> None:
        super().__init__()
        self.used: list[int] = []
        self.pending: list[int] = []
        self.timesteps: list[int] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.used.append(sum(len(episode) for episode in buffer.finished))
        self.pending.append(buffer.n_pending_steps)
        self.timesteps.append(self.model.num_timesteps)


def make_vec_env_of(algo: type[BaseAlgorithm], vec_env_cls: type) -> VecEnv:
    """2 CartPoles (3 GridWorlds for the tabular methods)."""
    if algo in TABULAR:
        # (a SubprocVecEnv worker does not import sb3_course: the "module:EnvId" form registers GridWorld-v0 there)
        return make_vec_env("sb3_course:GridWorld-v0", n_envs=3, seed=0, vec_env_cls=vec_env_cls)
    return make_vec_env("CartPole-v1", n_envs=2, vec_env_cls=vec_env_cls)


@pytest.fixture(scope="module")
def subproc_envs() -> Iterator[dict[str, VecEnv]]:
    """The SubprocVecEnvs of the module, by env id, started once (each worker imports torch: seconds)."""
    envs: dict[str, VecEnv] = {}
    yield envs
    for env in envs.values():
        env.close()


def vec_env_run(algo: type[BaseAlgorithm], env: VecEnv) -> tuple[np.ndarray, list[th.Tensor], int]:
    """A seeded run: the actions, the parameters, the timesteps."""
    # (the model seeds the envs again: the same start states whatever ran on them before)
    if algo in TABULAR:
        model, n_steps = make_model(algo, env, gamma=1.0), 3000
    else:
        model, n_steps = make_model(algo, env, **({} if algo is REINFORCE else dict(train_freq=50))), 100
    recorder, updates = Recorder("actions"), UpdateRecorder()
    model.learn(n_steps, callback=[recorder, updates] if algo is REINFORCE else recorder)
    params = [param.detach().clone() for param in model.policy.parameters()]
    if algo is REINFORCE:
        assert len(updates.used) == model._n_updates >= 2
        for i in range(len(updates.used)):
            assert sum(updates.used[: i + 1]) + updates.pending[i] == updates.timesteps[i]
    if algo in TABULAR:
        assert np.any(params[0].numpy() != 0)
    return recorder.stacked("actions"), params, model.num_timesteps


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_subproc_vec_env_matches_dummy(algo, subproc_envs):
    """SubprocVecEnv gives the same run as DummyVecEnv (same seeds, same terminal observations): same actions, weights."""
    key = "GridWorld-v0" if algo in TABULAR else "CartPole-v1"
    if key not in subproc_envs:
        subproc_envs[key] = make_vec_env_of(algo, SubprocVecEnv)
    actions_subproc, params_subproc, steps_subproc = vec_env_run(algo, subproc_envs[key])
    actions_dummy, params_dummy, steps_dummy = vec_env_run(algo, make_vec_env_of(algo, DummyVecEnv))
    assert steps_subproc == steps_dummy >= 100
    np.testing.assert_array_equal(actions_subproc, actions_dummy)
    for param_subproc, param_dummy in zip(params_subproc, params_dummy, strict=True):
        if algo in TABULAR:
            np.testing.assert_array_equal(param_subproc.numpy(), param_dummy.numpy())
        else:
            assert th.allclose(param_subproc, param_dummy)


@pytest.mark.parametrize("algo", [REINFORCE, FQI])
def test_vec_normalize(algo):
    env = VecNormalize(counter_vec_env([3, 5]), norm_reward=True)
    model = make_model(algo, env, **({} if algo is REINFORCE else dict(train_freq=20, gradient_steps=5, batch_size=8)))
    model.learn(40)
    assert model._n_updates >= 2
    assert env.obs_rms.count > 40
    assert_finite_parameters(model)


# ---- REINFORCE: whole episodes from a VecEnv ------------------------------------------------------------------------


class CounterEnv(gym.Env):
    """
    ``obs = [t, episode, ident]`` with ``t`` the step index in the episode; ``r_t = t + 1``; the episode terminates after
    ``length`` steps. The reset observation (``t = 0``, next episode) differs from the terminal one (``t = length``).
    """

    def __init__(self, length: int, ident: int = 0):
        self.observation_space = spaces.Box(-1.0, 1e6, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.length = length
        self.ident = ident
        self.episode = -1
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.t, self.episode, self.ident], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        assert self.action_space.contains(action)
        self.t += 1
        return self._obs(), float(self.t), self.t >= self.length, False, {}


def counter_vec_env(lengths: list[int], max_episode_steps: list[int | None] | None = None) -> DummyVecEnv:
    limits = max_episode_steps or [None] * len(lengths)

    def make(ident: int):
        def _init():
            env = CounterEnv(lengths[ident], ident)
            if limits[ident] is not None:
                env = gym.wrappers.TimeLimit(env, limits[ident])
            return env

        return _init

    return DummyVecEnv([make(ident) for ident in range(len(lengths))])


class EpisodeRecorder(BaseCallback):
    """Record every step (the obs the action was chosen from, the action) and the episodes of every update."""

    model: REINFORCE

    def __init__(self) -> None:
        super().__init__()
        self.chosen: dict[tuple[int, ...], np.ndarray] = {}
        self.updates: list[list[Episode]] = []
        self.pending: list[int] = []
        self.timesteps: list[int] = []
        self.pending_at_start: list[int] = []

    def _on_rollout_start(self) -> None:
        self.pending_at_start.append(self.model.rollout_buffer.n_pending_steps)

    def _on_step(self) -> bool:
        assert isinstance(self.model._last_obs, np.ndarray)
        for obs, action in zip(self.model._last_obs, self.locals["actions"], strict=True):
            key = tuple(int(x) for x in obs)
            assert key not in self.chosen, f"step {key} seen twice"
            self.chosen[key] = np.copy(action)
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.updates.append(list(buffer.finished))
        self.pending.append(buffer.n_pending_steps)
        self.timesteps.append(self.model.num_timesteps)


def check_episode(episode: Episode, length: int, recorder: EpisodeRecorder) -> tuple[int, int]:
    obs = episode.observations
    assert isinstance(obs, np.ndarray) and obs.shape == (len(episode), 3)
    ident, number = int(obs[0, 2]), int(obs[0, 1])
    assert len(episode) == length
    # s_0 .. s_{T-1}, in order, all from the same episode of the same env
    np.testing.assert_array_equal(obs[:, 0], np.arange(length))
    assert (obs[:, 1] == number).all() and (obs[:, 2] == ident).all()
    # s_T is the true last observation, not the reset observation [0, number + 1, ident]
    np.testing.assert_array_equal(episode.final_observation, [length, number, ident])
    np.testing.assert_array_equal(episode.rewards, np.arange(1, length + 1))
    # a_t is the action chosen in s_t
    for t in range(length):
        np.testing.assert_array_equal(episode.actions[t], recorder.chosen[(t, number, ident)])
    return ident, number


@pytest.mark.parametrize("baseline", ["none", "value"])
@pytest.mark.parametrize("n_episodes", [1, 2, 4])
def test_reinforce_episodes_across_updates(baseline, n_episodes):
    """With envs of different episode lengths, episodes cross updates: no step is lost, duplicated or misplaced."""
    lengths = [3, 5, 7]
    model = REINFORCE(
        "MlpPolicy",
        counter_vec_env(lengths),
        n_episodes=n_episodes,
        baseline=baseline,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    recorder = EpisodeRecorder()
    model.learn(90, callback=recorder)
    assert model._n_updates == len(recorder.updates)

    seen = {ident: [] for ident in range(3)}  # the episode numbers of each env
    n_used = 0
    for episodes, pending, timesteps in zip(recorder.updates, recorder.pending, recorder.timesteps, strict=True):
        assert len(episodes) >= n_episodes
        for episode in episodes:
            ident, number = check_episode(episode, lengths[int(episode.observations[0, 2])], recorder)
            assert episode.terminated and not episode.truncated
            seen[ident].append(number)
        n_used += sum(len(episode) for episode in episodes)
        # every step collected so far is either in a used episode or pending
        assert n_used + pending == timesteps
    # every env's episodes are used once each, in order, none skipped
    for ident, numbers in seen.items():
        assert numbers == list(range(len(numbers))), ident
        assert len(numbers) >= 90 // 3 // lengths[ident] - 1
    # partial episodes were carried over to the next update (the test checked something)
    assert max(recorder.pending) > 0
    assert recorder.pending_at_start[1:] == recorder.pending[:-1]
    assert len(recorder.chosen) == model.num_timesteps


def test_reinforce_collect_rollouts_buffer():
    """collect_rollouts fills the EpisodeBuffer until n_episodes episodes are finished; pop_finished empties it."""
    lengths = [2, 3, 4]
    model = REINFORCE("MlpPolicy", counter_vec_env(lengths), n_episodes=3, policy_kwargs=dict(net_arch=[16]), device="cpu")
    _, callback = model._setup_learn(100, callback=EpisodeRecorder())
    assert isinstance(callback, EpisodeRecorder)
    buffer = model.rollout_buffer
    assert model.collect_rollouts(model.env, callback, buffer, n_rollout_steps=1)
    # env 0 ends at steps 2 and 4, env 1 at step 3, env 2 at step 4: four episodes after 4 steps
    assert model.num_timesteps == 4 * 3
    assert buffer.n_finished == 4
    assert buffer.n_pending_steps == 1  # env 1, one step into its second episode
    episodes = buffer.pop_finished()
    assert [len(episode) for episode in episodes] == [2, 3, 2, 4]
    assert [int(episode.observations[0, 2]) for episode in episodes] == [0, 1, 0, 2]
    assert buffer.n_finished == 0 and buffer.pop_finished() == []
    assert buffer.n_pending_steps == 1

    assert model.collect_rollouts(model.env, callback, buffer, n_rollout_steps=1)
    # env 0 and env 1 end at step 6, env 0 and env 2 at step 8; env 1 is two steps into its third episode
    assert model.num_timesteps == 8 * 3
    episodes = buffer.pop_finished()
    assert [len(episode) for episode in episodes] == [2, 3, 2, 4]
    for episode in episodes:
        check_episode(episode, lengths[int(episode.observations[0, 2])], callback)
    assert buffer.n_pending_steps == 2
    assert 11 + sum(len(episode) for episode in episodes) + buffer.n_pending_steps == model.num_timesteps


def test_reinforce_truncated_vs_terminated():
    """A TimeLimit cut is a truncation: flagged, with its true final observation, bootstrapped by V(s_T)."""
    model = REINFORCE(
        "MlpPolicy",
        counter_vec_env([100, 3], max_episode_steps=[4, None]),
        n_episodes=4,
        baseline="value",
        gamma=0.9,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    recorder = EpisodeRecorder()
    model._setup_learn(100, callback=recorder)
    assert model.collect_rollouts(model.env, recorder, model.rollout_buffer, n_rollout_steps=1)
    episodes = model.rollout_buffer.pop_finished()
    assert len(episodes) == 4  # env 1 ends at steps 3 and 6, env 0 is cut off at steps 4 and 8
    for episode in episodes:
        ident = int(episode.observations[0, 2])
        check_episode(episode, 4 if ident == 0 else 3, recorder)
        assert episode.truncated == (ident == 0)
        assert episode.terminated == (ident == 1)

    # the bootstrap uses V of the true final observation s_T
    batch = model.make_batch(episodes)
    with th.no_grad():
        for i, episode in enumerate(episodes):
            start = sum(len(e) for e in episodes[:i])
            last_return = batch.returns[start + len(episode) - 1].item()
            bootstrap = 0.0
            if episode.truncated:
                final_obs = th.as_tensor(episode.final_observation[None])
                bootstrap = model.policy.predict_values(final_obs).item()
            assert last_return == pytest.approx(episode.rewards[-1] + 0.9 * bootstrap, rel=1e-5)


def test_reinforce_reset_discards_pending_episodes():
    model = REINFORCE(
        "MlpPolicy", counter_vec_env([2, 9]), n_episodes=1, verbose=1, policy_kwargs=dict(net_arch=[16]), device="cpu"
    )
    model.learn(4)
    pending = model.rollout_buffer.n_pending_steps
    assert pending > 0

    # continuing keeps the running episodes
    recorder = EpisodeRecorder()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(4, reset_num_timesteps=False, callback=recorder)
    assert not [w for w in caught if "discarded" in str(w.message)]
    assert recorder.pending_at_start[0] == pending

    # a new learn() resets the envs: the unfinished episodes cannot be continued
    pending = model.rollout_buffer.n_pending_steps
    assert pending > 0
    recorder = EpisodeRecorder()
    with pytest.warns(UserWarning, match=f"{pending} steps of unfinished episodes were discarded"):
        model.learn(4, callback=recorder)
    assert recorder.pending_at_start[0] == 0


def test_reinforce_vec_frame_stack():
    """Stacked observations are stored by value: each episode sees its own frames."""
    env = VecFrameStack(counter_vec_env([3, 4]), n_stack=2)
    model = REINFORCE("MlpPolicy", env, n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    _, callback = model._setup_learn(100)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=1)
    for episode in model.rollout_buffer.pop_finished():
        length = len(episode)
        obs = episode.observations
        assert obs.shape == (length, 6)
        np.testing.assert_array_equal(obs[:, 3], np.arange(length))  # newest frame
        np.testing.assert_array_equal(obs[1:, 0], np.arange(length - 1))  # previous frame
        assert (obs[0, :3] == 0).all()  # nothing before the reset
        np.testing.assert_array_equal(episode.final_observation[3:], [length, obs[0, 4], obs[0, 5]])
        np.testing.assert_array_equal(episode.final_observation[:3], obs[-1, 3:])


# ---- FQI: rounds of N transitions -----------------------------------------------------------------------------------


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
@pytest.mark.parametrize("kind", list(ENVS))
def test_fqi_vec_env_train_freq(vec_env_cls, kind):
    """N = 7 transitions per round with 2 envs: ceil(7 / 2) = 4 steps, 8 transitions, per round."""
    vec_env_kwargs = dict(start_method="fork") if vec_env_cls is SubprocVecEnv else None
    env = make_vec_env(ENVS[kind], n_envs=2, seed=0, vec_env_cls=vec_env_cls, vec_env_kwargs=vec_env_kwargs)
    rounds = []  # the timesteps at the end of each round

    class Rounds(BaseCallback):
        def _on_rollout_end(self) -> None:
            rounds.append(self.model.num_timesteps)

        def _on_step(self) -> bool:
            return True

    model = FQI("MlpPolicy", env, **fqi_kwargs(train_freq=7, n_iterations=1, gradient_steps=2, batch_size=4))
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
def test_fqi_terminal_observations_stored(vec_env_cls):
    """At an episode's end the buffer's s' is the terminal observation (not the reset one); truncations are timeouts."""
    env_fns = [lambda: Counter(3), lambda: gym.wrappers.TimeLimit(Counter(None), max_episode_steps=4)]
    env = SubprocVecEnv(env_fns, start_method="fork") if vec_env_cls is SubprocVecEnv else DummyVecEnv(env_fns)
    model = FQI("MlpPolicy", env, **fqi_kwargs(train_freq=24, n_iterations=1, gradient_steps=1))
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
