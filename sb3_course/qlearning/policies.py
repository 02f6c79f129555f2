from sb3_course.common.tabular_policy import TabularPolicy

__all__ = ["TabularPolicy"]
