# @package _global_
# CartPole-v1 with RL Zoo's tuned DQN settings ("Almost Tuned"), with SB3's meaning for each: source
# https://github.com/DLR-RM/rl-baselines3-zoo/blob/master/hyperparams/dqn.yml (CartPole-v1); SB3's DQN
# defaults where the file sets nothing (Adam, Huber loss, max_grad_norm 10, epsilon from 1.0).
# RL Zoo's benchmark: 500.0 at 50k env steps (one run, deterministic evaluation).
env:
  id: CartPole-v1
agent:
  lr: 2.3e-3              # learning_rate
  batch_size: 64          # batch_size
  memory_size: 100000     # buffer_size
  learn_start: 1000       # learning_starts
  gamma: 0.99             # gamma
  target_update_env_steps: 10  # target_update_interval (env steps)
  learn_every: 256        # train_freq
  gradient_steps: 128     # gradient_steps
  exploration_fraction: 0.16   # exploration_fraction
  exploration_final_eps: 0.04  # exploration_final_eps
  hidden: [256, 256]      # policy_kwargs net_arch
  optimizer: adam         # SB3's default optimizer (torch.optim.Adam defaults)
  loss: huber             # SB3's smooth L1
  max_grad_norm: 10.0     # SB3's default
  v_min: -100.0           # C51's support (algo=rainbow), our choice: returns here are within [0, 100]
  v_max: 100.0
train:
  max_env_steps: 50000    # n_timesteps
  max_episodes: 1000000   # the env-step budget decides
  stop_on_loop: false
  log_every: 128          # at most one TensorBoard point per env step (>= gradient_steps)
  log_stats_every: 1280
  eval_period: 2500
  keep_best: true
