# Tabular Expected SARSA hyperparameters, in rl-zoo3's format: one entry per gymnasium env id, plus `default`.
# Discrete observations and actions only (the toy-text envs, GridWorld-v0); `policy` is always 'TabularPolicy'.
# `learning_rate` is the TD step size alpha (a float or the zoo's `lin_0.1` schedule); epsilon-greedy exploration
# decreases linearly from `exploration_initial_eps` (1.0) to `exploration_final_eps` over `exploration_fraction`.
#
# Scored exactly (no evaluation noise): `python benchmarks/tabular_tuning.py --algo expected_sarsa --env ENV --seeds 0 1 2`
# trains each seed with the entry and computes, from the env's P table, the expected return of the learned greedy
# policy from the start distribution within the env's time limit, next to an optimal policy's.

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 2e5 steps): 0.7298 / 0.7298 / 0.7298 (optimum 0.7402 within the
# 100-step limit); learning_rate 0.1, exploration_final_eps 0.05, exploration_fraction 0.5: 0.7298 / 0.7281 / 0.7298.
# Rescored 2026-12-16, greedy ties broken at random (issue 11): the same; CliffWalking-v1 and GridWorld-v0 below too.
FrozenLake-v1:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: 'TabularPolicy'
  learning_rate: 0.05
  gamma: 0.99
  exploration_fraction: 0.8
  exploration_final_eps: 0.0

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 1e5 steps): -17 / -17 / -17, the safe path as SARSA's (optimum -13);
# also -17 with learning_rate 0.5, exploration_final_eps 0, exploration_fraction 0.8.
CliffWalking-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 3e5 steps): 7.93 / 7.93 / 7.93, the optimum. Rescored 2026-12-16,
# greedy ties broken at random (issue 11): 7.923 / 7.930 / 7.923, the optimum on seed 1 only (not retuned).
Taxi-v4:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 2e4 steps): -2.0 / -2.0 / -2.0, the optimum.
GridWorld-v0:
  n_envs: 8
  n_timesteps: !!float 2e4
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 1.0
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Untuned for other envs: the CliffWalking-v1 / Taxi-v4 settings.
default:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05
