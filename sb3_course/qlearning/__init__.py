from sb3_course.qlearning.policies import TabularPolicy
from sb3_course.qlearning.qlearning import QLearning

__all__ = ["QLearning", "TabularPolicy"]
