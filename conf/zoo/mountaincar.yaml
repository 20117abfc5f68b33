# @package _global_
# MountainCar-v0 with RL Zoo's tuned DQN settings, with SB3's meaning for each: source
# https://github.com/DLR-RM/rl-baselines3-zoo/blob/master/hyperparams/dqn.yml (MountainCar-v0); SB3's DQN
# defaults where the file sets nothing (Adam, Huber loss, max_grad_norm 10, epsilon from 1.0).
# RL Zoo's benchmark: -100.8 at 120k env steps (one run, deterministic evaluation).
env:
  id: MountainCar-v0
agent:
  lr: 4.0e-3              # learning_rate
  batch_size: 128         # batch_size
  memory_size: 10000      # buffer_size
  learn_start: 1000       # learning_starts
  gamma: 0.98             # gamma
  target_update_env_steps: 600  # target_update_interval (env steps)
  learn_every: 16         # train_freq
  gradient_steps: 8       # gradient_steps
  exploration_fraction: 0.2    # exploration_fraction
  exploration_final_eps: 0.07  # exploration_final_eps
  hidden: [256, 256]      # policy_kwargs net_arch
  optimizer: adam
  loss: huber
  max_grad_norm: 10.0
  v_min: -50.0            # C51's support (algo=rainbow), our choice: returns here are within [-50, 0]
  v_max: 0.0
train:
  max_env_steps: 120000   # n_timesteps
  max_episodes: 1000000
  stop_on_loop: false
  log_every: 80
  log_stats_every: 800
  eval_period: 6000
  keep_best: true
