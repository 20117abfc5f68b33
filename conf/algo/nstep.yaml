# @package _global_
# 3-step returns (as in Rainbow, Hessel et al. 2018).
algo: nstep
agent:
  n_step: 3
