from sb3_course.planning.dynamic_programming import (
    PlanningResult,
    epsilon_greedy_policy,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)
from sb3_course.planning.grid import GridLayout
from sb3_course.planning.mdp import TabularMDP
from sb3_course.planning.plots import plot_values

__all__ = [
    "GridLayout",
    "PlanningResult",
    "TabularMDP",
    "epsilon_greedy_policy",
    "plot_values",
    "policy_evaluation",
    "policy_iteration",
    "value_iteration",
]
