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

# Tuned 2026-12-13 (greedy 10 episodes every 20k steps, seeds 0-1, 200k steps): constant 3e-3 reached -80 / -78
# (last 3 evaluations -80,-82,-82 / -80,-78,-96); lin_1e-2 stayed at -500 on both seeds. See docs/benchmarks.md.
Acrobot-v1:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  n_episodes: 8
  learning_rate: !!float 3e-3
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
