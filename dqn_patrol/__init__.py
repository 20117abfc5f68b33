"""dqn_patrol: a from-scratch DQN reproduction of Zheng et al., Symmetry 2022, 14, 132.

Importing the package registers the Gymnasium environment ``dqn_patrol/PatrolRing-v0``.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_ID = "dqn_patrol/PatrolRing-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="dqn_patrol.env:PatrolRingEnv")
