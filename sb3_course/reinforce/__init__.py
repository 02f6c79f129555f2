from sb3_course.reinforce.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_course.reinforce.reinforce import REINFORCE

__all__ = ["REINFORCE", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
