"""
``sb3_course.policies.DQN2013CNN``, the network of Mnih et al. (2013): its layers and size, its use by stock DQN
and as the default of our CnnPolicy (FQI, REINFORCE), and the zoo's Atari pipeline on Pong through the launcher.
"""

from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers.launcher import output, run_module
from stable_baselines3 import DQN
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.vec_env import VecTransposeImage
from torch import nn

from sb3_course import FQI, REINFORCE
from sb3_course.policies import DQN2013CNN

ATARI_SPACE = spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8)  # 4 stacked 84x84 frames, channel-first
# Hand-computed size for 4x84x84 inputs: conv 8x8 s4 -> 16x20x20, conv 4x4 s2 -> 32x9x9 = 2592 features
CONV1 = 4 * 16 * 8 * 8 + 16  # 4112
CONV2 = 16 * 32 * 4 * 4 + 32  # 8224
FC = 2592 * 256 + 256  # 663808
N_PARAMETERS = CONV1 + CONV2 + FC  # 676144


def n_parameters(module: nn.Module) -> int:
    return sum(parameter.numel() for parameter in module.parameters())


def test_layers():
    extractor = DQN2013CNN(ATARI_SPACE)
    assert extractor.features_dim == 256
    conv1, relu1, conv2, relu2, flatten = extractor.cnn
    assert isinstance(conv1, nn.Conv2d) and (conv1.in_channels, conv1.out_channels) == (4, 16)
    assert conv1.kernel_size == (8, 8) and conv1.stride == (4, 4) and conv1.padding == (0, 0)
    assert isinstance(conv2, nn.Conv2d) and (conv2.in_channels, conv2.out_channels) == (16, 32)
    assert conv2.kernel_size == (4, 4) and conv2.stride == (2, 2) and conv2.padding == (0, 0)
    assert isinstance(relu1, nn.ReLU) and isinstance(relu2, nn.ReLU) and isinstance(flatten, nn.Flatten)
    linear, relu3 = extractor.linear
    assert isinstance(linear, nn.Linear) and (linear.in_features, linear.out_features) == (2592, 256)
    assert isinstance(relu3, nn.ReLU)
    images = th.rand(3, 4, 84, 84)
    assert conv1(images).shape == (3, 16, 20, 20)
    assert conv2(conv1(images)).shape == (3, 32, 9, 9)
    assert extractor(images).shape == (3, 256)


def test_parameter_count():
    assert n_parameters(DQN2013CNN(ATARI_SPACE)) == N_PARAMETERS == 676_144
    # features_dim is the width of the fully connected layer; any image of at least 20x20 works
    assert n_parameters(DQN2013CNN(ATARI_SPACE, features_dim=32)) == CONV1 + CONV2 + 2592 * 32 + 32
    small = DQN2013CNN(spaces.Box(0, 255, shape=(1, 20, 20), dtype=np.uint8))
    assert small.linear[0].in_features == 32  # 20x20 -> 4x4 -> 1x1, the smallest image


@pytest.mark.parametrize(
    "space, match",
    [
        (spaces.Box(-1.0, 1.0, shape=(4, 84, 84), dtype=np.float32), "DQN2013CNN only with images"),
        (spaces.Box(0, 255, shape=(84,), dtype=np.uint8), "DQN2013CNN only with images"),
        (spaces.Discrete(4), r"DQN2013CNN only with images, not with Discrete\(4\)"),
        (spaces.Box(0, 255, shape=(4, 16, 16), dtype=np.uint8), "at least 20x20 pixels"),
    ],
    ids=str,
)
def test_rejects_non_images(space, match):
    with pytest.raises(ValueError, match=match):
        DQN2013CNN(space)


def test_normalized_images():
    space = spaces.Box(0.0, 1.0, shape=(4, 84, 84), dtype=np.float32)
    assert DQN2013CNN(space, normalized_image=True)(th.rand(2, 4, 84, 84)).shape == (2, 256)
    # our policies pass normalized_image=True themselves with normalize_images=False, as SB3 does for NatureCNN
    tiny_fqi = dict(buffer_size=20, train_freq=10, n_iterations=1, gradient_steps=2, batch_size=4)
    for algo_class, kwargs in [(FQI, tiny_fqi), (REINFORCE, {})]:
        env = FakeImageEnv(n_channels=4, channel_first=True)
        env.observation_space = space
        model = algo_class("CnnPolicy", env, policy_kwargs=dict(normalize_images=False), device="cpu", seed=0, **kwargs)
        assert model.policy.features_extractor_kwargs == {"normalized_image": True}
        model.learn(20)


def atari_like_env() -> FakeImageEnv:
    # 84x84x4 channel-last uint8 frames, as the zoo's AtariWrapper + VecFrameStack produce
    return FakeImageEnv(action_dim=6, screen_height=84, screen_width=84, n_channels=4)


def test_stock_dqn():
    model = DQN(
        "CnnPolicy",
        atari_like_env(),
        policy_kwargs=dict(features_extractor_class=DQN2013CNN, net_arch=[]),
        learning_starts=20,
        buffer_size=100,
        batch_size=8,
        train_freq=4,
        seed=0,
        device="cpu",
    )
    assert isinstance(model.get_env(), VecTransposeImage)
    q_net = model.policy.q_net
    assert isinstance(q_net.features_extractor, DQN2013CNN)
    # features -> Q-values directly: the 2013 network's 256 units then one linear output per action
    assert n_parameters(q_net) == N_PARAMETERS + 256 * 6 + 6
    # the policy's preprocessing (channel-last -> channel-first by the VecTransposeImage, uint8 / 255) gives (batch, 256)
    obs = model.get_env().reset()  # type: ignore[union-attr]
    assert obs.shape == (1, 4, 84, 84)
    obs_tensor, _ = model.policy.obs_to_tensor(obs)
    features = q_net.extract_features(obs_tensor, q_net.features_extractor)
    assert features.shape == (1, 256)
    assert th.allclose(features, q_net.features_extractor(obs_tensor.float() / 255.0))
    weight = q_net.features_extractor.cnn[0].weight.detach().clone()
    model.learn(40)
    assert model._n_updates > 0 and not th.equal(weight, q_net.features_extractor.cnn[0].weight)


def test_stock_policies_need_net_arch_for_it():
    # why the docs say net_arch=[]: SB3 drops its default [64, 64] hidden layers for NatureCNN only
    model = DQN("CnnPolicy", atari_like_env(), policy_kwargs=dict(features_extractor_class=DQN2013CNN), buffer_size=10)
    assert model.policy.net_arch == [64, 64]


def test_fqi_cnn_policies_default_to_it():
    discrete = FQI("CnnPolicy", atari_like_env(), buffer_size=10, device="cpu")
    assert discrete.policy.features_extractor_class is DQN2013CNN
    assert isinstance(discrete.policy.q_net.features_extractor, DQN2013CNN)
    assert discrete.policy.net_arch == []  # the Q-network of the slides: 256 features -> one Q-value per action
    assert n_parameters(discrete.policy.q_net) == N_PARAMETERS + 256 * 6 + 6
    assert isinstance(discrete.policy.q_net_target.features_extractor, DQN2013CNN)
    continuous = FQI("CnnPolicy", FakeImageEnv(n_channels=4, discrete=False), buffer_size=10, device="cpu")
    assert type(continuous.policy).__name__ == "ContinuousCnnPolicy"
    assert isinstance(continuous.policy.q_net.features_extractor, DQN2013CNN)
    # NatureCNN on request
    nature = FQI("CnnPolicy", atari_like_env(), buffer_size=10, policy_kwargs=dict(features_extractor_class=NatureCNN))
    assert isinstance(nature.policy.q_net.features_extractor, NatureCNN) and nature.policy.net_arch == []


@pytest.mark.parametrize("baseline", ["none", "value"])
def test_reinforce_cnn_policy_defaults_to_it(baseline):
    model = REINFORCE("CnnPolicy", atari_like_env(), baseline=baseline, device="cpu")
    policy = model.policy
    assert isinstance(policy.features_extractor, DQN2013CNN)
    assert policy.net_arch == [] and len(policy.actor) == 0  # features -> action logits
    assert n_parameters(policy.features_extractor) + n_parameters(policy.action_net) == N_PARAMETERS + 256 * 6 + 6
    if baseline == "value":
        assert isinstance(policy.vf_features_extractor, DQN2013CNN)
        assert policy.vf_features_extractor is not policy.features_extractor


def test_zoo_namespaces():
    import rl_zoo3.exp_manager
    import rl_zoo3.utils

    from sb3_course.launcher.zoo import register_with_zoo

    register_with_zoo()
    for module in (rl_zoo3.exp_manager, rl_zoo3.utils):
        kwargs = eval("dict(features_extractor_class=DQN2013CNN, net_arch=[])", vars(module))
        assert kwargs == dict(features_extractor_class=DQN2013CNN, net_arch=[])


# ---------------------------------------------------------------------- Pong through the zoo's Atari pipeline

# a few hundred steps with real gradient steps (learning_starts < n), small buffers
PONG = ["--env", "PongNoFrameskip-v4", "-n", "300", "--seed", "0", "--num-threads", "1"]
PONG_PARAMS = {
    "dqn": ["learning_starts:100", "buffer_size:1000", "policy_kwargs:dict(features_extractor_class=DQN2013CNN, net_arch=[])"],
    # the shipped fqi.yml `atari` entry (its policy_kwargs name DQN2013CNN) with a tiny schedule
    "fqi": ["learning_starts:100", "buffer_size:1000", "train_freq:100", "n_iterations:1", "gradient_steps:5"],
}


@pytest.mark.parametrize("algo", ["dqn", "fqi"])
def test_pong(tmp_path: Path, algo: str):
    pytest.importorskip("ale_py")
    pytest.importorskip("cv2")
    proc = run_module(
        "train", "--algo", algo, *PONG, "-f", str(tmp_path), "-params", *PONG_PARAMS[algo], cwd=tmp_path, timeout=180
    )
    assert proc.returncode == 0, output(proc)
    assert "Stacking 4 frames" in proc.stdout and "VecTransposeImage" in proc.stdout

    algo_class = DQN if algo == "dqn" else FQI
    model = algo_class.load(tmp_path / algo / "PongNoFrameskip-v4_1" / "PongNoFrameskip-v4.zip", device="cpu", buffer_size=1)
    assert model.num_timesteps == 300 and model._n_updates > 0
    assert model.observation_space == spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8)  # after VecTransposeImage
    assert model.action_space == spaces.Discrete(6)
    q_net = model.policy.q_net
    assert isinstance(q_net.features_extractor, DQN2013CNN)
    assert n_parameters(q_net) == N_PARAMETERS + 256 * 6 + 6
