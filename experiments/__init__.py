"""Experiments and benchmarks around dqn_patrol (not part of the installed package)."""
