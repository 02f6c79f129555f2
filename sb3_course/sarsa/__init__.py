from sb3_course.sarsa.policies import TabularPolicy
from sb3_course.sarsa.sarsa import SARSA

__all__ = ["SARSA", "TabularPolicy"]
