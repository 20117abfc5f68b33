from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from dqn_patrol.env.maps import (
    MOVES_4,
    MOVES_8,
    MapError,
    build_route,
    corridor30,
    find_hole,
    load_map,
    parse_ascii,
    ring30,
    to_ascii,
    winding,
)
from dqn_patrol.env.rules import crossing
from tests.conftest import SMALL_RING


def _assert_valid_route(pmap, route, moves=MOVES_4):
    cells = route.cells
    assert cells[0] == cells[-1] == pmap.start
    for a, b in pairwise(cells):
        assert (b[0] - a[0], b[1] - a[1]) in moves
        assert pmap.grid[b] == 0
    assert abs(winding(cells, route.hole)) == 1
    assert route.targets[-1] == len(cells) - 1


def test_ring30_is_a_closed_ring():
    m = ring30()
    assert m.grid.shape == (30, 30)
    assert m.grid[0].all() and m.grid[-1].all() and m.grid[:, 0].all() and m.grid[:, -1].all()
    assert m.grid[4:26, 4:26].all()  # the black core
    assert not m.grid[1:4, 1:29].any()  # a corridor three cells wide
    route = build_route(m, 8, MOVES_4)
    _assert_valid_route(m, route)
    assert len(route.cells) - 1 == 94  # once round the core, hugging it
    assert len(route.targets) == 8


def test_corridor30_is_seeded_and_keeps_the_loop():
    a, b, c = corridor30(0, 12), corridor30(0, 12), corridor30(1, 12)
    assert np.array_equal(a.grid, b.grid)
    assert not np.array_equal(a.grid, c.grid)
    base = corridor30(0, 0).grid
    assert int(a.grid.sum() - base.sum()) == 12
    assert not base[1:6, 1:29].any()  # the widened corridor: five cells
    _assert_valid_route(a, build_route(a, 16, MOVES_4))


def test_ascii_round_trip_and_route_on_a_new_shape(write_map):
    m = load_map(str(write_map(SMALL_RING)))
    assert m.grid.shape == (9, 12) and m.start == (1, 5)
    assert to_ascii(m) == "\n".join(SMALL_RING) + "\n"
    route = build_route(m, 4, MOVES_4)
    _assert_valid_route(m, route)
    _assert_valid_route(m, build_route(m, 4, MOVES_8), MOVES_8)


def test_user_waypoints_define_the_targets(write_map):
    rows = [list(r) for r in SMALL_RING]
    rows[2][10], rows[6][6], rows[5][1] = "1", "2", "3"
    m = load_map(str(write_map(["".join(r) for r in rows])))
    assert m.waypoints == ((2, 10), (6, 6), (5, 1))
    route = build_route(m, 99, MOVES_4)  # segments is ignored when the map names its waypoints
    assert [route.cells[t] for t in route.targets] == [(2, 10), (6, 6), (5, 1), (1, 5)]
    _assert_valid_route(m, route)


def test_waypoints_that_do_not_go_round_are_refused(write_map):
    rows = [list(r) for r in SMALL_RING]
    rows[1][8] = "1"  # S -> 1 -> S goes there and back, never round the core
    with pytest.raises(MapError, match="do not lead once round"):
        build_route(load_map(str(write_map(["".join(r) for r in rows]))), 1, MOVES_4)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("\n\n", "empty"),
        ("####\n#S.#\n###\n", "unequal length"),
        ("####\n#Sx#\n####\n", "unknown character 'x' at row 2, column 3"),
        ("####\n#..#\n####\n", "no 'S'"),
        ("####\n#SS#\n####\n", "more than one 'S'"),
        ("#####\n#S12#\n#3..#\n#####\n".replace("3", "4"), "numbered 1..3"),
    ],
)
def test_malformed_ascii_is_refused_with_the_file_name(text, match):
    with pytest.raises(MapError, match=match) as err:
        parse_ascii(text, "bad.txt")
    assert "bad.txt" in str(err.value)


def test_a_map_without_a_closed_loop_is_refused(write_map):
    open_room = ["#####", "#S..#", "#...#", "#####"]
    with pytest.raises(MapError, match="no closed loop"):
        build_route(load_map(str(write_map(open_room))), 2, MOVES_4)
    cut = [list(r) for r in SMALL_RING]
    cut[1][6] = cut[2][6] = "#"  # a wall across the top corridor cuts the ring
    with pytest.raises(MapError, match="no closed loop"):
        build_route(load_map(str(write_map(["".join(r) for r in cut]))), 2, MOVES_4)


def test_missing_map_file():
    with pytest.raises(MapError, match="no such map file"):
        load_map("does/not/exist.txt")


def test_crossing_and_winding_signs():
    hole = (5, 5)
    assert crossing((2, 5), (2, 6), hole) == 1
    assert crossing((2, 6), (2, 5), hole) == -1
    assert crossing((7, 5), (7, 6), hole) == 0  # below the hole: not on the ray
    assert crossing((2, 4), (2, 5), hole) == 0
    square = [(2, 2), (2, 8), (8, 8), (8, 2), (2, 2)]
    walk = []
    for a, b in pairwise(square):
        n = max(abs(b[0] - a[0]), abs(b[1] - a[1]))
        walk += [(a[0] + (b[0] - a[0]) * k // n, a[1] + (b[1] - a[1]) * k // n) for k in range(n)]
    walk.append((2, 2))
    assert winding(walk, hole) == 1
    assert winding(walk[::-1], hole) == -1


def test_hole_is_the_largest_inner_obstacle():
    m = corridor30(0, 12)
    hole = find_hole(m.grid, m.start, m.name)
    assert m.grid[hole] == 1
    # The core (rows/cols 6..23) or a random obstacle touching it; never the border or a lone obstacle.
    assert 5 <= hole[0] <= 24 and 5 <= hole[1] <= 24


def ring_text(side: int) -> str:
    """A square ring map ``side`` cells a side: a frame, a core a tenth of the side in from it, S on the top row."""
    w = max(3, side // 10)
    rows = []
    for r in range(side):
        row = "".join(
            "#" if r in (0, side - 1) or c in (0, side - 1) or (w < r < side - 1 - w and w < c < side - 1 - w) else "."
            for c in range(side)
        )
        rows.append(row)
    rows[1] = rows[1][: side // 2] + "S" + rows[1][side // 2 + 1 :]
    return "\n".join(rows) + "\n"


def test_a_map_above_the_size_bound_is_refused_at_once_and_one_at_it_builds(write_map, tmp_path):
    from dqn_patrol.env import PatrolRingEnv
    from dqn_patrol.env.maps import MAX_MAP_SIDE

    with pytest.raises(MapError, match=rf"over\.txt: 40,602 bytes, larger than the {MAX_MAP_SIDE} x {MAX_MAP_SIDE}"):
        load_map(str(write_map(ring_text(MAX_MAP_SIDE + 1), "over.txt")))  # longer than any map of the bound
    wide = "\n".join(["#" * (MAX_MAP_SIDE + 1)] * 10)  # a short file, too wide: the parser's check
    with pytest.raises(MapError, match=rf"wide: 10 rows x {MAX_MAP_SIDE + 1} columns, larger than the"):
        parse_ascii(wide, "wide")
    huge = tmp_path / "huge.txt"
    with huge.open("wb") as f:  # 3000 x 3000 cells, sparse: refused by its size, never read
        f.truncate(3000 * 3001)
    with pytest.raises(MapError, match=r"huge\.txt: 9,003,000 bytes, larger than the 200 x 200 cells allowed"):
        load_map(str(huge))
    at_bound = write_map(ring_text(MAX_MAP_SIDE), "bound.txt")
    env = PatrolRingEnv(map=str(at_bound))
    assert env.pmap.grid.shape == (MAX_MAP_SIDE, MAX_MAP_SIDE) and env.num_segments == 16
