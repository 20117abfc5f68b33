from __future__ import annotations

import numpy as np
import pytest

from dqn_patrol.reward import bonus_mask, reward

MU = 0.5


def figure4_grid() -> np.ndarray:
    """Figure 4's situation: a free area with one obstacle to the lower left of the green point."""
    grid = np.zeros((7, 7), dtype=np.uint8)
    grid[4, 1] = 1
    return grid


def test_figure4_blue_point_earns_mu_green_point_does_not():
    grid = figure4_grid()
    blue, green = (2, 4), (3, 2)  # green's lower-left neighbour (4, 1) is the obstacle
    assert reward(grid, blue, target=(6, 6), mu=MU) == MU
    assert reward(grid, green, target=(6, 6), mu=MU) == 0.0


@pytest.mark.parametrize(
    ("cell", "expected"),
    [
        ((4, 1), -1.0),  # an obstacle
        ((-1, 3), -1.0),  # outside the grid counts as an obstacle
        ((5, 5), 1.0),  # the target
        ((3, 4), MU),  # 3x3 block free
        ((5, 2), 0.0),  # next to the obstacle
        ((0, 3), 0.0),  # on the edge: part of its block is outside the grid
    ],
)
def test_eq7_cases(cell, expected):
    assert reward(figure4_grid(), cell, target=(5, 5), mu=MU) == expected


def test_target_beats_bonus_and_mu_zero_is_conventional_dqn():
    grid = figure4_grid()
    assert reward(grid, (2, 4), target=(2, 4), mu=MU) == 1.0
    assert reward(grid, (2, 4), target=(6, 6), mu=0.0) == 0.0


def test_bonus_mask_matches_the_definition():
    rng = np.random.default_rng(0)
    grid = (rng.random((9, 11)) < 0.15).astype(np.uint8)
    mask = bonus_mask(grid)
    padded = np.pad(grid, 1, constant_values=1)
    for r in range(9):
        for c in range(11):
            assert mask[r, c] == (not padded[r : r + 3, c : c + 3].any())
