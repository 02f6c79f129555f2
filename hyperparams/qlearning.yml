# Tabular Q-learning hyperparameters, in rl-zoo3's format: one entry per gymnasium env id, plus `default`.
# Discrete observations and actions only (the toy-text envs, GridWorld-v0); `policy` is always 'TabularPolicy'.
# `learning_rate` is the TD step size alpha (a float or the zoo's `lin_0.1` schedule); epsilon-greedy exploration
# decreases linearly from `exploration_initial_eps` (1.0) to `exploration_final_eps` over `exploration_fraction`.
#
# Scored exactly (no evaluation noise): `python benchmarks/tabular_tuning.py --algo qlearning --env ENV --seeds 0 1 2`
# trains each seed with the entry and computes, from the env's P table, the expected return of the learned greedy
# policy from the start distribution within the env's time limit, next to an optimal policy's.

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 1e5 steps): 0.7402 / 0.7402 / 0.7402, the optimum (0.7402 within
# the 100-step limit; 0.82 without it). Rescored 2026-12-16, greedy ties broken at random (issue 11): the same, and
# the same for the three entries below.
FrozenLake-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 1e5 steps): -13 / -13 / -13, the optimum: the path along the cliff.
CliffWalking-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 3e5 steps): 7.93 / 7.93 / 7.93, the optimum (7.93).
Taxi-v4:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 2e4 steps): -2.0 / -2.0 / -2.0, the optimum (minus the mean
# distance to the nearest terminal corner).
GridWorld-v0:
  n_envs: 8
  n_timesteps: !!float 2e4
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 1.0
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Untuned for other envs: the settings that reached the optimum on FrozenLake-v1, CliffWalking-v1 and Taxi-v4.
default:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05
