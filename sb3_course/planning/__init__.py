from sb3_course.planning.dynamic_programming import (
    PlanningResult,
    epsilon_greedy_policy,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)
from sb3_course.planning.mdp import TabularMDP

__all__ = ["PlanningResult", "TabularMDP", "epsilon_greedy_policy", "policy_evaluation", "policy_iteration", "value_iteration"]
