"""Identity learning (SB3's test_identity.py): REINFORCE learns to repeat the observation, to 90% of the maximum reward."""

import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox, IdentityEnvMultiBinary, IdentityEnvMultiDiscrete
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_course import REINFORCE

# env, learning steps, learning rate; episodes of 100 steps, reward 1 per correct step: the maximum is 100
CASES = {
    "Discrete": (lambda: IdentityEnv(4), 12_000, 1e-2),
    "MultiDiscrete": (lambda: IdentityEnvMultiDiscrete(2), 20_000, 1e-2),
    "MultiBinary": (lambda: IdentityEnvMultiBinary(2), 12_000, 1e-2),
    "Box": (lambda: IdentityEnvBox(eps=0.5), 20_000, 3e-3),
}


@pytest.mark.parametrize("space", CASES)
@pytest.mark.parametrize("baseline", ["mean", "value"])
def test_identity(space: str, baseline: str):
    make_env, n_steps, learning_rate = CASES[space]
    env = make_vec_env(make_env, n_envs=2, seed=0)
    model = REINFORCE(
        "MlpPolicy",
        env,
        learning_rate=learning_rate,
        n_episodes=4,
        gamma=0.9,
        baseline=baseline,
        normalize_advantage=True,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
        device="cpu",
    )
    model.learn(n_steps)
    # raises AssertionError below 90% of the maximum reward
    evaluate_policy(model, make_vec_env(make_env, n_envs=1, seed=1), n_eval_episodes=5, reward_threshold=90, warn=False)
