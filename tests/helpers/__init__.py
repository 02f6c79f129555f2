"""
What several test files share, defined once, one module per concern (pytest puts tests/ on the path: a test imports
from the module of its concern, ``from helpers.envs import SpaceEnv``; nothing is re-exported here):

- ``algos``: the table of our algorithms the generic tests are parametrized over (``MODEL_LIST``, ``TABULAR``,
  ``ZOO_NAMES``, ``TINY``, ``DEFAULT_ENV``, ``LOSS_KEYS``) and the models built from it (``make_model``, ...)
- ``envs``: toy envs (``SpaceEnv``, ``ShiftedSpacesEnv``, ``NanAfterEnv``, ...), the wrappers ``CountSteps`` and
  ``StepLog`` and what they recorded (``logged_env``, ``step_log``, ...)
- ``callbacks``: callbacks that stop or record a run (``StopAfter``, ``Recorder``, ...) and logging (``CaptureWriter``,
  ``read_progress``, ``learn_logged``)
- ``asserts``: asserts on models and their states (``assert_same_state``, ...) and ``greedy``
- ``networks``: ``FlattenBatchNormDropoutExtractor`` and ``set_linear``
- ``datasets``: a hand-made offline dataset (``ROWS``, ``hand_made_buffer``) and the offline FQI on it
- ``identity``: an FQI whose hyperparameters are all away from their defaults, on the identity envs
- ``launcher``: the launcher in a subprocess (``run_module``, ``headless_env``, ``output``, ...) and ``chdir``
"""
