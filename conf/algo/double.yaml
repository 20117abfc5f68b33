# @package _global_
# Double DQN (van Hasselt et al. 2016): Eval_net picks a', Target_net values it.
algo: double
agent:
  double: true
