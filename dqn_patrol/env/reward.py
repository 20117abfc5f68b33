"""The reward and punishment function of eq. (7), section 3.3.

    r(i, j) = -1   if (i, j) is an obstacle
               1   if (i, j) is the target point
              mu   if no cell of the 3x3 block centred on (i, j) is an obstacle
               0   otherwise

Cells outside the grid count as obstacles. Blocked cells (section 3.2) are obstacles from the moment they
are blocked, so they also take the bonus away from their neighbours.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dqn_patrol.env.rules import legal_move, move_case, reward_case

OBSTACLE_REWARD = -1.0
TARGET_REWARD = 1.0
# Potential-based shaping (Ng, Harada and Russell 1999), beyond the paper: none = eq. (7) with its mu bonus;
# potential = eq. (7) at mu = 0 plus gamma Phi(s') - Phi(s), Phi(s) = mu [s is a bonus cell]; progress = the same
# with Phi(s) = mu gamma^d(s), d the walking distance to the target. Phi is 0 at a real terminal.
SHAPINGS = ("none", "potential", "progress")


def reward_table(mu: float) -> np.ndarray:
    """Eq. (7)'s reward of each case, indexed by PLAIN, BONUS, TARGET, COLLISION (float64; the cases are
    :mod:`dqn_patrol.env.rules`')."""
    return np.array([0.0, mu, TARGET_REWARD, OBSTACLE_REWARD])


def bonus_mask(grid: np.ndarray) -> np.ndarray:
    """Boolean (H, W): the cells whose 3x3 block holds no obstacle, i.e. where eq. (7) pays mu."""
    padded = np.pad(grid, 1, constant_values=1)
    h, w = grid.shape
    blocked = np.zeros((h, w), dtype=bool)
    for dr in range(3):
        for dc in range(3):
            blocked |= padded[dr : dr + h, dc : dc + w] == 1
    return ~blocked


def walking_distance(grid: np.ndarray, target: tuple[int, int], moves: Sequence[tuple[int, int]]) -> np.ndarray:
    """(H, W) float64: the fewest moves from each free cell to ``target`` on ``grid`` (inf where unreachable).

    A breadth-first search backwards from the target; ``moves`` and their legality are the env's (``legal_move``,
    no corner cutting), which are symmetric, so the distance from a cell equals the distance to it.
    """
    dist = np.full(grid.shape, np.inf)
    dist[target] = 0.0
    frontier = [target]
    while frontier:
        nxt = []
        for cell in frontier:
            for move in moves:
                n = legal_move(grid, cell, move)
                if n is not None and dist[n] == np.inf:
                    dist[n] = dist[cell] + 1.0
                    nxt.append(n)
        frontier = nxt
    return dist


def potential(shaping: str, bonus: np.ndarray, distance: np.ndarray | None, gamma: float) -> np.ndarray | None:
    """(H, W) float64: Phi(s) / mu for every cell (None for no shaping): the bonus cells, or gamma^d(s)."""
    if shaping == "none":
        return None
    if shaping == "potential":
        return bonus.astype(np.float64)
    assert distance is not None
    return np.where(np.isfinite(distance), np.power(gamma, np.where(np.isfinite(distance), distance, 0.0)), 0.0)


def reward(grid: np.ndarray, cell: tuple[int, int], target: tuple[int, int], mu: float) -> float:
    """Eq. (7) for the cell the robot moved onto (a direct, unoptimised reading for tests and docs)."""
    h, w = grid.shape
    r, c = cell
    collision = not (0 <= r < h and 0 <= c < w) or bool(grid[r, c])
    bonus = not collision and bool(bonus_mask(grid)[r, c])
    return float(reward_table(mu)[reward_case(move_case(collision, bonus), not collision and cell == target)])
