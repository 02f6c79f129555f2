from sb3_course.expected_sarsa.expected_sarsa import ExpectedSARSA
from sb3_course.expected_sarsa.policies import TabularPolicy

__all__ = ["ExpectedSARSA", "TabularPolicy"]
