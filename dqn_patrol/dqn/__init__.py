"""The learning side of DQN: network, TD targets, losses, optimizers, replay memory and the learners."""
