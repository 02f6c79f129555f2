from sb3_course.fqi.fqi import FQI
from sb3_course.fqi.policies import CEMQPolicy, CnnPolicy, FQIPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["FQI", "CEMQPolicy", "CnnPolicy", "FQIPolicy", "MlpPolicy", "MultiInputPolicy"]
