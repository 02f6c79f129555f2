from sb3_course.tabular.expected_sarsa import ExpectedSARSA
from sb3_course.tabular.policies import TabularPolicy
from sb3_course.tabular.qlearning import QLearning
from sb3_course.tabular.sarsa import SARSA
from sb3_course.tabular.td import TabularAlgorithm

__all__ = ["SARSA", "ExpectedSARSA", "QLearning", "TabularAlgorithm", "TabularPolicy"]
