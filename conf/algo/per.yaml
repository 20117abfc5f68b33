# @package _global_
# Prioritized replay (Schaul et al. 2016), proportional, alpha 0.6, beta 0.4 -> 1.
algo: per
agent:
  prioritized: true
