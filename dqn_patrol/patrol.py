"""A greedy patrol: the trained policy, started at S, driven round the whole loop (the testing stage, 4.3)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.maps import Cell


@dataclass
class PatrolResult:
    completed: bool  # reached the last target (S) having gone round, without a collision
    collisions: int
    steps: int
    segments_reached: int
    path: list[Cell] = field(default_factory=list)
    blocked: list[Cell] = field(default_factory=list)
    reason: str = ""


def greedy_patrol(env: PatrolRingEnv, policy: Callable[[np.ndarray], int]) -> PatrolResult:
    """Run ``policy`` from S through every segment; stop at the first collision, step cap or repeated state.

    The policy is deterministic and the env too, so a (cell, segment) pair seen twice means the robot is
    caught in a cycle that never ends: it is reported at once instead of running out the step cap.
    """
    obs, _ = env.reset(options={"restart": True})
    path, seen = [env.agent_pos], {(env.agent_pos, 0)}
    steps = 0
    while True:
        obs, _, _, truncated, info = env.step(policy(obs))
        steps += 1
        path.append(env.agent_pos)
        if info["collision"]:
            return PatrolResult(False, 1, steps, info["segment"], path, _blocked(env), "collision")
        if info["loop_completed"]:
            return PatrolResult(True, 0, steps, env.num_segments, path, _blocked(env), "loop completed")
        if info["target_reached"]:
            obs, _ = env.reset()
            seen = set()
        elif truncated:
            return PatrolResult(False, 0, steps, info["segment"], path, _blocked(env), "step cap")
        state = (env.agent_pos, env.segment)
        if state in seen:
            return PatrolResult(False, 0, steps, env.segment, path, _blocked(env), "cycle")
        seen.add(state)


def _blocked(env: PatrolRingEnv) -> list[Cell]:
    return [(int(r), int(c)) for r, c in np.argwhere(env.blocked)]
