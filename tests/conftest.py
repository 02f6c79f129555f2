import os

import torch as th
from hypothesis import HealthCheck, settings

# the suite runs with pytest -n 2 on 2 cores: one torch thread per worker avoids oversubscription
th.set_num_threads(1)

# Hypothesis: few examples in `make test` (the suite's time), many in `make fuzz` (HYPOTHESIS_PROFILE=fuzz).
# No deadline: a shared 2-core machine makes example times noisy, and the suite asserts no timings.
settings.register_profile("ci", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
