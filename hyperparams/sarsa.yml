# Tabular SARSA hyperparameters, in rl-zoo3's format: one entry per gymnasium env id, plus `default`.
# Discrete observations and actions only (the toy-text envs, GridWorld-v0); `policy` is always 'TabularPolicy'.
# `learning_rate` is the TD step size alpha (a float or the zoo's `lin_0.1` schedule); epsilon-greedy exploration
# decreases linearly from `exploration_initial_eps` (1.0) to `exploration_final_eps` over `exploration_fraction`.
# SARSA learns the value of its own epsilon-greedy policy: while epsilon > 0 it prefers actions that are safe
# under exploration (CliffWalking-v1 below).
#
# Scored exactly (no evaluation noise): `python benchmarks/tabular_tuning.py --algo sarsa --env ENV --seeds 0 1 2`
# trains each seed with the entry and computes, from the env's P table, the expected return of the learned greedy
# policy from the start distribution within the env's time limit, next to an optimal policy's.

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 2e5 steps): 0.7298 / 0.7298 / 0.7298 (optimum 0.7402 within the
# 100-step limit); learning_rate 0.1: 0.7298 / 0.7298 / 0.5007; also 0.7298 on all three with 3e5 steps, or with
# exploration_final_eps=0 and exploration_fraction=0.8. Rescored 2026-12-16, greedy ties broken at random
# (issue 11): the same; CliffWalking-v1 and GridWorld-v0 below too.
FrozenLake-v1:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: 'TabularPolicy'
  learning_rate: 0.05
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 1e5 steps): -17 / -17 / -17: the safe path along the top row
# (optimum -13, Q-learning's path along the edge); still -17 with exploration_final_eps=0 and 2e5 steps.
CliffWalking-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 3e5 steps): 7.890 / 7.877 / 7.883 (optimum 7.93); with
# exploration_final_eps=0.05, exploration_fraction=0.5: 7.890 / 7.863 / 7.823. Rescored 2026-12-16, greedy ties
# broken at random (issue 11): 7.817 / 7.823 / 7.837 (not retuned).
Taxi-v4:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.8
  exploration_final_eps: 0.0

# Tuned 2026-12-13 (tabular_tuning.py, seeds 0-2, 2e4 steps): -2.0 / -2.0 / -2.0, the optimum.
GridWorld-v0:
  n_envs: 8
  n_timesteps: !!float 2e4
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 1.0
  exploration_fraction: 0.5
  exploration_final_eps: 0.05

# Untuned for other envs: the CliffWalking-v1 settings.
default:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'TabularPolicy'
  learning_rate: 0.1
  gamma: 0.99
  exploration_fraction: 0.5
  exploration_final_eps: 0.05
