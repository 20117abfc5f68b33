# @package _global_
# Algorithm 1 as the paper runs it: no extension (the default).
algo: dqn
