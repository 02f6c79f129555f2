"""REINFORCE with several envs: episodes collected from a VecEnv, adapted from SB3's tests/test_vec_envs.py."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize

from sb3_course import REINFORCE
from sb3_course.common.episodes import Episode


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

    def __init__(self):
        super().__init__()
        self.chosen: dict[tuple[int, int, int], np.ndarray] = {}
        self.updates: list[list[Episode]] = []
        self.pending: list[int] = []
        self.timesteps: list[int] = []
        self.pending_at_start: list[int] = []

    def _on_rollout_start(self) -> None:
        self.pending_at_start.append(self.model.rollout_buffer.n_pending_steps)

    def _on_step(self) -> bool:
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
def test_episodes_across_updates(baseline, n_episodes):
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

    seen: dict[int, list[int]] = {ident: [] for ident in range(3)}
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


def test_collect_rollouts_buffer():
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


def test_truncated_vs_terminated():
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


def test_reset_discards_pending_episodes():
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


class StepRecorder(BaseCallback):
    """Record the actions of every step and, at every update, the steps used and pending."""

    def __init__(self):
        super().__init__()
        self.actions: list[np.ndarray] = []
        self.used: list[int] = []
        self.pending: list[int] = []
        self.timesteps: list[int] = []

    def _on_step(self) -> bool:
        self.actions.append(np.copy(self.locals["actions"]))
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.used.append(sum(len(episode) for episode in buffer.finished))
        self.pending.append(buffer.n_pending_steps)
        self.timesteps.append(self.model.num_timesteps)


def run_cartpole(vec_env_cls, n_envs: int = 2):
    env = make_vec_env("CartPole-v1", n_envs=n_envs, vec_env_cls=vec_env_cls)
    model = REINFORCE("MlpPolicy", env, n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    recorder = StepRecorder()
    model.learn(100, callback=recorder)
    params = [param.detach().clone() for param in model.policy.parameters()]
    env.close()
    assert len(recorder.used) == model._n_updates >= 2
    for i in range(len(recorder.used)):
        assert sum(recorder.used[: i + 1]) + recorder.pending[i] == recorder.timesteps[i]
    return np.concatenate(recorder.actions), params, model.num_timesteps


def test_subproc_vec_env_matches_dummy():
    """SubprocVecEnv gives the same run as DummyVecEnv (same seeds, same terminal observations)."""
    actions_subproc, params_subproc, steps_subproc = run_cartpole(SubprocVecEnv)
    actions_dummy, params_dummy, steps_dummy = run_cartpole(DummyVecEnv)
    assert steps_subproc == steps_dummy >= 100
    np.testing.assert_array_equal(actions_subproc, actions_dummy)
    for param_subproc, param_dummy in zip(params_subproc, params_dummy, strict=True):
        assert th.allclose(param_subproc, param_dummy)


def test_vec_frame_stack():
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


def test_vec_normalize():
    env = VecNormalize(counter_vec_env([3, 5]), norm_reward=True)
    model = REINFORCE("MlpPolicy", env, n_episodes=2, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0)
    model.learn(40)
    assert model._n_updates >= 2
    assert env.obs_rms.count > 40
    for param in model.policy.parameters():
        assert th.isfinite(param).all()
