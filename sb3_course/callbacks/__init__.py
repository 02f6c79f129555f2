"""
Callbacks of the course, usable from Python and from a zoo yml ``callback:`` entry with keyword arguments:

* :class:`QValueBiasCallback`: the bias ``Q(s_t, a_t) - G_t`` of the value estimate against the discounted return
  actually obtained by the greedy policy (the over-estimation of Q-learning, measured);
* :class:`DatasetRecorderCallback`: every transition an algorithm collects, written to a local Minari dataset (the
  experience of one algorithm becomes the offline dataset of another, e.g. PPO's for FQI);
* :class:`SolvedCallback`: the first timestep at which the evaluation mean reaches a threshold (the env's
  ``reward_threshold`` by default), optionally stopping training there.

The zoo builds the callbacks of a yml entry before any env exists, so the evaluation callbacks build their eval env
from the training env when training starts (:func:`make_eval_env_like`)::

    CartPole-v1:
      callback:
        - sb3_course.callbacks.QValueBiasCallback: {eval_freq: 10000, n_eval_episodes: 5}
        - sb3_course.callbacks.SolvedCallback: {eval_freq: 10000, stop_training: true}
        - sb3_course.callbacks.DatasetRecorderCallback: {dataset_id: cartpole/dqn-v0}

See docs/algorithms/callbacks.md.
"""

from sb3_course.callbacks.dataset_recorder import DatasetRecorderCallback
from sb3_course.callbacks.evaluation import EvaluationCallback, SolvedCallback
from sb3_course.callbacks.q_bias import QValueBiasCallback
from sb3_course.callbacks.value_map import ValueMapCallback
from sb3_course.common.eval_env import make_eval_env_like

__all__ = [
    "DatasetRecorderCallback",
    "EvaluationCallback",
    "QValueBiasCallback",
    "SolvedCallback",
    "ValueMapCallback",
    "make_eval_env_like",
]
