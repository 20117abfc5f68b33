# @package _global_
# Dueling head (Wang et al. 2016): Q = V + A - mean A.
algo: dueling
agent:
  dueling: true
