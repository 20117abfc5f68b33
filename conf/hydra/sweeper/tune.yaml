# `make tune`'s search (hydra-optuna-sweeper, the `tune` extra): TPE over the reward's mu and two agent keys,
# minimising what `python -m dqn_patrol.train` returns (dqn_patrol/analysis/objective.py: the IQM of learning
# steps to the first greedy loop over the trial's train.num_seeds seeds, a seed that never completes one counted
# at its budget). Every key of the plugin's OptunaSweeperConf can be set here or on the command line, e.g.
#   python -m dqn_patrol.train -m hydra/sweeper=tune hydra.sweeper.n_trials=40 'agent.gamma=interval(0.8,0.99)'
# (a search-space override on the command line is added to `params`). The sampler is seeded, and the same
# parameters give the same run, so the same command suggests the same trials again: a rerun into the same sweep
# dir reports finished trials instead of retraining them.
defaults:
  - optuna
  - _self_

direction: minimize
n_trials: 30
n_jobs: 2  # trials per batch: TPE suggests this many at once, the launcher runs them side by side
# A trial with a diverged seed (a large agent.lr) fails its job; Optuna records it as FAIL and the study goes on
# (the plugin's default, 0, ends the study at the first failure, and the seeded rerun would fail the same way).
max_failure_rate: 1.0
sampler:
  seed: 0
params:
  # A constant mu (eq. 7). The exact optimum stops reaching targets at mu = 1 - gamma = 0.1 at gamma = 0.9
  # (python -m dqn_patrol.optimum): the range spans both sides of it.
  mu: interval(0.0, 0.2)
  agent.lr: tag(log, interval(0.001, 0.1))
  agent.replace_target_iter: choice(50, 100, 200, 400)
