"""dqn_patrol: a from-scratch DQN reproduction of Zheng et al., Symmetry 2022, 14, 132.

Importing the package registers the Gymnasium environment ``dqn_patrol/PatrolRing-v0``. The Python API
(:mod:`dqn_patrol.api`): ``dqn_patrol.train(overrides, run_dir)``, ``dqn_patrol.load_policy(run_dir)`` and
``dqn_patrol.evaluate(run_dir, episodes=N)``; each is loaded on first use (torch and Hydra take a second).
"""

from typing import Any

from dqn_patrol.startup import install

install()  # before the slow imports: a Ctrl-C while a CLI starts is one line and exit 130

from gymnasium.envs.registration import register, registry  # noqa: E402

__version__ = "0.1.0"

ENV_ID = "dqn_patrol/PatrolRing-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="dqn_patrol.env:PatrolRingEnv")


def __getattr__(name: str) -> Any:
    # The CLI modules dqn_patrol.train and dqn_patrol.evaluate are callable: importing them by name (which sets
    # the package attribute to the module) keeps dqn_patrol.train(...) and dqn_patrol.evaluate(...) working.
    if name in ("train", "evaluate"):
        import importlib

        return importlib.import_module(f"dqn_patrol.{name}")
    if name == "load_policy":
        from dqn_patrol.evaluate import load_policy

        return load_policy
    raise AttributeError(f"module 'dqn_patrol' has no attribute {name!r}")
