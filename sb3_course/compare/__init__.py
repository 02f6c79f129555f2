"""
``sb3-course compare``: reference comparisons over seeds and envs, with rliable's statistics (docs/compare.md).
The command is ``sb3_course.launcher.commands.compare``; this face stays light, as Ray workers import it to train a run.
"""

from sb3_course.compare.runs import RunSpec, collect_zoo_run, from_logs, run_training

__all__ = ["RunSpec", "collect_zoo_run", "from_logs", "run_training"]
