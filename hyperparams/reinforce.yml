# REINFORCE (Monte-Carlo policy gradient) hyperparameters, in rl-zoo3's format:
# one entry per gymnasium env id, plus `default` for any other env.
# `learning_rate` accepts the zoo's schedules (`lin_1e-3`); `vf_learning_rate` must be a plain float.
# `n_episodes` is the number of complete episodes collected per policy update.

# Tuned 2026-12-13 (/tmp tuning script, EvalCallback greedy 10 episodes every 5k steps, seeds 0-4, 100k steps):
# lin_1e-2 reached mean 500 at 20k/5k/15k/15k/10k steps and stayed at 500 for the last 3 evaluations on all 5 seeds
# (constant 1e-2: solved fast but one seed collapsed to 232; constant 3e-3: solved in 15k-35k). See docs/benchmarks.md.
CartPole-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_episodes: 8
  learning_rate: lin_1e-2
  gamma: 0.99
  reward_to_go: True
  baseline: 'value'
  n_value_epochs: 5
  normalize_advantage: True
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

# Tuned 2026-12-24 (sb3-course compare, greedy 10 episodes every 10k steps, 100k steps, seeds 0-4, the best two
# confirmed on 5-9; report seeds 40-49 fixed before tuning). The 2026-12-13 entry (8 envs / 8 episodes, constant 3e-3)
# ended at IQM -403.1 on 0-4: 2 seeds ended no training episode before the 500-step limit (uniform random never does).
# Final IQM on 0-4: 4 / 2 / 1 envs -230.1 / -223.9 / -254.0, 4 envs with 5e-3 -105.0, 8 with 1e-2 -500.0, 4 with
# ent_coef 0.01 -91.3; with normalize (VecNormalize, obs and reward; obs alone -358.0) 4 envs -86.9, 8 envs -90.2,
# 2 envs -126.7; 4 envs and lin_1e-2 -84.2 (5-9: -82.1; 0-9: -83.1, 10/10 at -100, 6/10 stable), lin_5e-3 -84.2 (a
# seed at -500), lin_7e-3 -87.6, lin_2e-2 -246.0, +ent_coef 0.01 / 0.003 -94.5 / -98.7, gamma 0.98 -93.6, 10 value
# epochs -110.9, vf_learning_rate 3e-3 -84.3; 8 envs and lin_1e-2 -87.5 (0-9: -90.8). Report, seeds 40-49, 100k:
# IQM -82.0 [-92.2, -76.0], 10/10 at -100, 6/10 stable; the zoo's A2C -83.1 [-86.6, -80.1], 10/10, 8/10 stable;
# P(REINFORCE > A2C) = 0.56 [0.28, 0.83]. See docs/benchmarks.md.
Acrobot-v1:
  normalize: True
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_episodes: 4
  learning_rate: lin_1e-2
  gamma: 0.99
  reward_to_go: True
  baseline: 'value'
  n_value_epochs: 5
  normalize_advantage: True
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

# Tuned 2026-12-13 (greedy 10 episodes every 100k steps, seed 0, 1M steps): constant 3e-3 ended at -30/-15/-19
# (best -15); 1e-3 ended at -118/-78/-75. Not solved (200). See docs/benchmarks.md.
LunarLander-v3:
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_episodes: 16
  learning_rate: !!float 3e-3
  gamma: 0.99
  reward_to_go: True
  baseline: 'value'
  n_value_epochs: 5
  normalize_advantage: True
  policy_kwargs: "dict(net_arch=[64, 64])"

# Tuned 2026-12-13 (greedy 10 episodes every 50k steps, seed 0, 300k steps): 3e-3 reached -865 at best (last
# -1032), 1e-3 -940. Plain Monte-Carlo REINFORCE is far from solving Pendulum (-150): reported, not tuned further.
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  n_episodes: 8
  learning_rate: !!float 3e-3
  gamma: 0.9
  reward_to_go: True
  baseline: 'value'
  n_value_epochs: 5
  normalize_advantage: True
  policy_kwargs: "dict(net_arch=[64, 64])"

# Not tuned: a conservative first guess for any other env (4 envs, constant 1e-3, value baseline).
default:
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_episodes: 4
  learning_rate: !!float 1e-3
  gamma: 0.99
  reward_to_go: True
  baseline: 'value'
  normalize_advantage: True
  policy_kwargs: "dict(net_arch=[64, 64])"
