from sb3_course.planning.dynamic_programming import PlanningResult, policy_evaluation, policy_iteration, value_iteration
from sb3_course.planning.mdp import TabularMDP

__all__ = ["PlanningResult", "TabularMDP", "policy_evaluation", "policy_iteration", "value_iteration"]
