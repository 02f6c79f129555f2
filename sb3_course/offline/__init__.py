from sb3_course.offline.collect import collect_dataset
from sb3_course.offline.datasets import load_dataset, load_minari_episodes, minari_to_replay_buffer

__all__ = ["collect_dataset", "load_dataset", "load_minari_episodes", "minari_to_replay_buffer"]
