"""
Features extractors (the torso of a policy's networks), in the style of SB3's ``common/torch_layers.py``.
Public face: :mod:`sb3_course.policies`.
"""

from typing import Any

import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from torch import nn

# The smallest image side DQN2013CNN accepts: 8x8 stride 4 must leave at least 4 pixels for the 4x4 stride 2
_MIN_SIDE = 20


class DQN2013CNN(BaseFeaturesExtractor):
    """
    CNN of the first DQN paper, the Q-network of the lectures:
        Mnih, Volodymyr, et al. "Playing Atari with Deep Reinforcement Learning." NIPS Deep Learning Workshop (2013).
        https://arxiv.org/abs/1312.5602

    84x84x4 input (4 stacked grey frames), 16 filters 8x8 stride 4, ReLU, 32 filters 4x4 stride 2, ReLU, a fully
    connected layer of 256 units, ReLU (the Q-values' linear layer is the policy's). It is also the network of
    A3C (Mnih et al. 2016, "Asynchronous Methods for Deep Reinforcement Learning"). SB3's ``NatureCNN`` is the
    larger network of the Nature paper (2015): 32/64/64 filters, 3 convolutions, 512 units.

    As ``NatureCNN``: the images are channel-first (SB3's ``VecTransposeImage`` transposes channel-last envs), the
    policy divides uint8 pixels by 255 (``normalize_images=True``), and the flattened size is found by a dummy
    forward pass, so any image of at least 20x20 pixels works. With SB3's own policies pass ``net_arch=[]`` as well
    (the 2013 Q-network has no hidden layer after the 256 units): they drop their default ``[64, 64]`` for
    ``NatureCNN`` only; our ``CnnPolicy`` defaults do it for both. Likewise, with ``normalize_images=False`` SB3
    passes ``normalized_image=True`` to ``NatureCNN`` only: our policies pass it to ``DQN2013CNN`` too; with SB3's
    own policies, give it in ``features_extractor_kwargs``.

    :param observation_space: The observation space of the environment (an image ``Box``, channel-first)
    :param features_dim: Number of features extracted (units of the fully connected layer)
    :param normalized_image: Whether to assume that the image is already normalized or not (this disables dtype and
        bounds checks): when True, it only checks that the space is a Box and has 3 dimensions.
        Otherwise, it checks that it has expected dtype (uint8) and bounds (values in [0, 255]).
    """

    def __init__(self, observation_space: gym.Space, features_dim: int = 256, normalized_image: bool = False) -> None:
        # ValueError, not SB3's assert: the check stays under ``python -O``
        if not isinstance(observation_space, spaces.Box) or not is_image_space(
            observation_space, check_channels=False, normalized_image=normalized_image
        ):
            raise ValueError(
                f"You should use DQN2013CNN only with images, not with {observation_space}\n"
                "(you are probably using `CnnPolicy` instead of `MlpPolicy` or `MultiInputPolicy`)\n"
                "If you are using a custom environment, please check it using SB3's env checker:\n"
                "https://stable-baselines3.readthedocs.io/en/master/common/env_checker.html.\n"
                "If you are using `VecNormalize` or already normalized channel-first images "
                "you should pass `normalize_images=False`:\n"
                "https://stable-baselines3.readthedocs.io/en/master/guide/custom_env.html"
            )
        n_input_channels, height, width = observation_space.shape
        if min(height, width) < _MIN_SIDE:
            raise ValueError(
                f"DQN2013CNN needs channel-first images of at least {_MIN_SIDE}x{_MIN_SIDE} pixels "
                f"(8x8 stride 4, then 4x4 stride 2), got the observation space {observation_space}"
            )
        super().__init__(observation_space, features_dim)
        # We assume CxHxW images (channels first)
        self.cnn = nn.Sequential(
            nn.Conv2d(n_input_channels, 16, kernel_size=8, stride=4, padding=0),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=4, stride=2, padding=0),
            nn.ReLU(),
            nn.Flatten(),
        )
        # Compute shape by doing one forward pass (84x84 -> 20x20 -> 9x9: 32 * 9 * 9 = 2592)
        with th.no_grad():
            n_flatten = self.cnn(th.as_tensor(observation_space.sample()[None]).float()).shape[1]
        self.linear = nn.Sequential(nn.Linear(n_flatten, features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))


# Image features extractors followed directly by the output layer (the Q-network's / actor's default ``net_arch=[]``)
CNN_EXTRACTORS: tuple[type[BaseFeaturesExtractor], ...] = (DQN2013CNN, NatureCNN)


def cnn_extractor_kwargs(
    features_extractor_class: type[BaseFeaturesExtractor],
    features_extractor_kwargs: dict[str, Any] | None,
    normalize_images: bool,
) -> dict[str, Any] | None:
    """
    SB3's ``BasePolicy`` passes ``normalized_image=True`` to ``NatureCNN`` when ``normalize_images=False`` (images
    normalized already, e.g. by ``VecNormalize``); do the same for ``DQN2013CNN``, which SB3 does not know.

    :param features_extractor_class: the policy's features extractor
    :param features_extractor_kwargs: its keyword arguments, as given to the policy
    :param normalize_images: whether the policy divides images by 255
    :return: the keyword arguments to pass on
    """
    if normalize_images or not issubclass(features_extractor_class, DQN2013CNN):
        return features_extractor_kwargs
    return {**(features_extractor_kwargs or {}), "normalized_image": True}
