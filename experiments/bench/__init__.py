"""``make bench``: throughput of dqn_patrol against Stable-Baselines3 DQN (see ``run.py``)."""
