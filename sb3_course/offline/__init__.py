from sb3_course.offline.collect import collect_dataset
from sb3_course.offline.datasets import load_dataset, load_minari_episodes, minari_to_replay_buffer
from sb3_course.offline.fqe import FQE, FQEResult

__all__ = ["FQE", "FQEResult", "collect_dataset", "load_dataset", "load_minari_episodes", "minari_to_replay_buffer"]
