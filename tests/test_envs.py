"""The lecture's grid world ``GridWorld-v0`` (``sb3_course.envs``): registered, checked, its dynamics, its rendering."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env

import sb3_course  # noqa: F401  (registers GridWorld-v0)
from sb3_course.envs import GridWorldEnv


def test_grid_world_registered_and_checked():
    env = gym.make("GridWorld-v0")
    assert env.spec is not None and env.spec.max_episode_steps == 100
    assert isinstance(env.unwrapped, GridWorldEnv)
    check_env(env.unwrapped)
    gym_check_env(GridWorldEnv(render_mode="ansi"))
    assert env.observation_space == spaces.Discrete(16) and env.action_space == spaces.Discrete(4)
    # the "module:EnvId" form, for processes that did not import sb3_course
    assert isinstance(gym.make("sb3_course:GridWorld-v0").unwrapped, GridWorldEnv)


def test_grid_world_dynamics_follow_p():
    env = GridWorldEnv()
    starts = set()
    for seed in range(200):
        state, _ = env.reset(seed=seed)
        starts.add(state)
        action = seed % 4
        ((_, next_state, reward, terminated),) = env.P[state][action]
        assert env.step(action)[:3] == (next_state, reward, terminated)
    # every non-terminal cell starts, never a terminal one
    assert starts == set(range(1, 15))
    # right / left / up / down from cell 5 (row 1, column 1); off-grid moves stay
    assert [env.P[5][a][0][1] for a in range(4)] == [6, 4, 1, 9]
    assert [env.P[3][a][0][1] for a in range(4)] == [3, 2, 3, 7]
    # entering a terminal corner costs -1 and terminates; the corner itself is absorbing with reward 0
    assert env.P[1][1] == [(1.0, 0, -1.0, True)]
    assert env.P[15][0] == [(1.0, 15, 0.0, True)]


def test_grid_world_renders():
    env = GridWorldEnv(render_mode="ansi")
    env.reset(seed=0)
    env.s = 6
    assert env.render() == "T . . .\n. . x .\n. . . .\n. . . T\n"
    env.step(0)
    assert env.render() == "  (Right)\nT . . .\n. . . x\n. . . .\n. . . T\n"
    image = GridWorldEnv(render_mode="rgb_array")
    image.reset(seed=0)
    frame = image.render()
    assert isinstance(frame, np.ndarray) and frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="Invalid render_mode='human'"):
        GridWorldEnv(render_mode="human")
    with pytest.raises(ValueError, match="Invalid size=1"):
        GridWorldEnv(size=1)
