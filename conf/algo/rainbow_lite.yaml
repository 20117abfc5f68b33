# @package _global_
# Double + dueling + 3-step returns + prioritized replay + Huber loss.
algo: rainbow_lite
agent:
  double: true
  dueling: true
  n_step: 3
  prioritized: true
  loss: huber
