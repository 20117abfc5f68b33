# @package _global_
# LunarLander with RL Zoo's tuned DQN settings (for LunarLander-v2, which Gymnasium 1.x names v3), with SB3's
# meaning for each: source https://github.com/DLR-RM/rl-baselines3-zoo/blob/master/hyperparams/dqn.yml
# (LunarLander-v2); SB3's DQN defaults where the file sets nothing (Adam, Huber loss, max_grad_norm 10,
# epsilon from 1.0). Needs Box2D (`make install-classic` installs it). RL Zoo's benchmark: 154.4 at 100k env steps.
env:
  id: LunarLander-v3
agent:
  lr: 6.3e-4              # learning_rate
  batch_size: 128         # batch_size
  memory_size: 50000      # buffer_size
  learn_start: 0          # learning_starts
  gamma: 0.99             # gamma
  target_update_env_steps: 250  # target_update_interval (env steps)
  learn_every: 4          # train_freq
  gradient_steps: 4       # gradient_steps: -1, i.e. as many as env steps collected (train_freq x 1 env)
  exploration_fraction: 0.12   # exploration_fraction
  exploration_final_eps: 0.1   # exploration_final_eps
  hidden: [256, 256]      # policy_kwargs net_arch
  optimizer: adam
  loss: huber
  max_grad_norm: 10.0
  v_min: -200.0           # C51's support (algo=rainbow), our choice: discounted returns here are within it
  v_max: 200.0
train:
  max_env_steps: 100000   # n_timesteps
  max_episodes: 1000000
  stop_on_loop: false
  log_every: 100
  log_stats_every: 1000
  eval_period: 5000
  keep_best: true
