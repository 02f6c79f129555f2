import torch as th

# the suite runs with pytest -n 2 on 2 cores: one torch thread per worker avoids oversubscription
th.set_num_threads(1)
