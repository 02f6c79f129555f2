"""
Networks of the lectures, usable with any SB3 algorithm, e.g. the 2013 DQN's CNN with stock DQN::

    DQN("CnnPolicy", env, policy_kwargs=dict(features_extractor_class=DQN2013CNN, net_arch=[]))

and in a zoo yml run by ``sb3-course``, which puts ``DQN2013CNN`` in the namespace where the zoo evaluates
``policy_kwargs`` (see :func:`sb3_course.launcher.zoo.register_with_zoo`)::

    policy_kwargs: "dict(features_extractor_class=DQN2013CNN, net_arch=[])"

``DQN2013CNN`` is the default features extractor of our ``CnnPolicy`` (FQI, REINFORCE).
"""

from sb3_course.common.torch_layers import DQN2013CNN

__all__ = ["DQN2013CNN"]
