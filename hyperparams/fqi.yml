# Fitted Q-Iteration hyperparameters, in rl-zoo3's format: one entry per gymnasium env id, plus `atari` and `default`.
# Named for the slides: `train_freq` is N (new transitions per collection round), `n_iterations` K (fitted
# Q-iterations per round), `gradient_steps` S (regression steps per iteration).
# Offline: add `-params dataset:"'namespace/name-v0'"` (a local Minari dataset) or a `.pkl` replay buffer path;
# then one timestep is one gradient step.

# Tuned on seeds 0-5 (benchmarks/fqi_oscillation.py, greedy 10 episodes every 2.5k steps, 50k steps; docs/benchmarks.md,
# "Why the iterates oscillate"), then on seeds 20-29 (which had been the report seeds of the 2-network entry).
# 2026-12-20: Q-networks and their min (n_critics, Maxmin Q-learning) keep the targets at the bound without damping;
# with the learning rate decaying to 0 (lin_1e-3), 6 of 6 reach mean >= 475 within 25k and 5 of 6 stay >= 475 for the
# last 3 evaluations (seeds 0-5). Reported on seeds 20-29 with n_critics=2, K=10, S=100: 7 of 10 and 6 of 10; the
# misses (the worst: a greedy policy letting the cart drift off the track) were the tuning seeds of the next step:
# n_critics=3 and K=20, S=50 (the same gradient steps, twice the Bellman backups) gave 5 of 5 within 25k and 5 of 5
# stable on seeds 22, 24, 25, 26, 28 (zoo runs, docs/benchmarks.md). Epsilon decays over 7.5k steps; gamma 0.98, N=1000.
# Report seeds 30-39, fixed before the run (2026-12-20): >= 475 within 25k on 10 of 10, stable for the last 3
# evaluations on 10 of 10 (the issue's bar: 9 and 9), final IQM 500.0. Rerun 2026-12-24 with the critics in one
# batched pass (other float rounding; benchmarks/reference/cartpole_report2.json): 9 of 10 and 9 of 10, IQM 500.0.
# Offline (20k gradient steps from zoo DQN buffers; tuning: DQN seeds 0-1, report: 10-14): this entry's S=50 lets the
# targets diverge on 3 of the 7 datasets (final >= 475 on 0 of 2 tuning, 4 of 5 report datasets); with
# `-params gradient_steps:100` (the S of the 2-network entry) the final model scores >= 475 on 2 of 2 and 5 of 5.
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: lin_1e-3
  batch_size: 256
  buffer_size: 100000
  train_freq: 1000
  n_iterations: 20
  gradient_steps: 50
  gamma: 0.98
  exploration_fraction: 0.15
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[64, 64], n_critics=3)"

# Not tuned: a first guess (the CartPole-v1 recipe, longer), checked on seed 0 only (2026-12-13: -66.1, -63.2, -65.5
# at 80k-100k). Reported on seeds 10-14, fixed in advance, against the zoo's DQN and QR-DQN at 100k steps
# (benchmarks/reference/acrobot_value.json): final IQM -68.8 [-71.6, -65.9], stable on 5 of 5; DQN -74.2, QR-DQN -75.3.
Acrobot-v1:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 256
  buffer_size: 100000
  train_freq: 1000
  n_iterations: 10
  gradient_steps: 100
  gamma: 0.99
  exploration_fraction: 0.2
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[256, 256])"

# Not tuned: first guess
MountainCar-v0:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 256
  buffer_size: 120000
  train_freq: 1000
  n_iterations: 10
  gradient_steps: 100
  gamma: 0.99
  exploration_fraction: 0.3
  exploration_final_eps: 0.07
  policy_kwargs: "dict(net_arch=[256, 256])"

# Not tuned: first guess
LunarLander-v3:
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  learning_rate: !!float 6.3e-4
  batch_size: 256
  buffer_size: 200000
  train_freq: 2000
  n_iterations: 10
  gradient_steps: 200
  gamma: 0.99
  exploration_fraction: 0.12
  exploration_final_eps: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

# Checked 2026-12-13 (zoo evaluation, greedy 10 episodes every 5k steps, seeds 0-1, 20k steps): -159/-133/-146/-99
# and -125/-117/-145/-138 at 5k/10k/15k/20k. Not tuned further. See docs/benchmarks.md.
Pendulum-v1:
  n_timesteps: !!float 2e4
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 256
  buffer_size: 50000
  train_freq: 1000
  n_iterations: 5
  gradient_steps: 200
  gamma: 0.99
  exploration_fraction: 0.3
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[64, 64], cem_iterations=3, cem_population=64, cem_elite_frac=0.1, cem_initial_std=1.0)"

# Checked 2026-12-13, not tuned (zoo evaluation, greedy 10 episodes every 10k steps, seeds 0-1, 50k steps): mean
# >= 90 (the env's threshold) at 50k (94.4) and from 30k (93.9, 93.5, 93.4). Uniformly random actions never reach
# the flag (an epsilon-greedy run saw 0 of 50 episodes succeed and learnt to stand still: return 0), so it explores
# as the zoo's TD3 / DDPG do here: the CEM action plus Ornstein-Uhlenbeck noise (std 0.5), no epsilon-greedy.
MountainCarContinuous-v0:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 256
  buffer_size: 50000
  train_freq: 1000
  n_iterations: 5
  gradient_steps: 200
  gamma: 0.99
  exploration_initial_eps: 0.0
  exploration_final_eps: 0.0
  noise_type: 'ornstein-uhlenbeck'
  noise_std: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], cem_iterations=3, cem_population=64, cem_elite_frac=0.1, cem_initial_std=1.0)"

# Not tuned, never run to the end: a first guess for Atari modelled on the zoo's dqn.yml `atari` entry (its Atari
# pipeline: AtariWrapper, 4 stacked frames; its buffer, learning rate, batch size, 100k random steps and exploration
# schedule). The Q-network is the one of the slides, the 2013 DQN's (sb3_course.policies.DQN2013CNN, also the
# CnnPolicy default; named here to be explicit). FQI's schedule is ours: K=4 fits of S=2500 steps after every
# N=10k new transitions, i.e. 1 gradient step per env step (the zoo's DQN: 1 per 4) and targets frozen for 2500
# gradient steps (DQN: 250).
atari:
  env_wrapper:
    - stable_baselines3.common.atari_wrappers.AtariWrapper
  frame_stack: 4
  n_timesteps: !!float 1e7
  policy: 'CnnPolicy'
  policy_kwargs: "dict(features_extractor_class=DQN2013CNN, net_arch=[])"
  learning_starts: 100000
  learning_rate: !!float 1e-4
  batch_size: 32
  buffer_size: 100000
  train_freq: 10000
  n_iterations: 4
  gradient_steps: 2500
  gamma: 0.99
  exploration_fraction: 0.1
  exploration_final_eps: 0.01
  target_batch_size: 1024

# Not tuned: first guess for any other env
default:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 256
  buffer_size: 100000
  train_freq: 1000
  n_iterations: 10
  gradient_steps: 100
  gamma: 0.99
  exploration_fraction: 0.2
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[64, 64])"
