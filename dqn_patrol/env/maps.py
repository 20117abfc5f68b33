"""Patrol maps: the paper's two grids, ASCII map files, and the closed loop through the start.

A map is a grid of cells, 1 = obstacle (the black cells of Figures 5 and 6), 0 = free, with a start cell
``S`` and optional user waypoints. The *patrol route* is a closed walk from ``S`` back to ``S`` that goes
once round the map's central obstacle (the "hole" of the ring). We find it exactly, for any map, with a
breadth-first search over (cell, winding parity): a walk that returns to ``S`` having crossed a ray cast from
the hole an odd number of times has gone round the hole. The shortest such walk is the route.

ASCII format: ``#`` obstacle, ``.`` free, ``S`` start (exactly one), ``1``..``9`` optional waypoints in patrol
order (free cells). Blank lines at the end are ignored; every row must have the same length.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np

from dqn_patrol.env.errors import SettingError
from dqn_patrol.env.rules import Cell, crossing, legal_move

# Moves as (d_row, d_col). The first four are the default action set; the last four are the diagonals.
MOVES_4: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
MOVES_8: tuple[Cell, ...] = (*MOVES_4, (-1, -1), (-1, 1), (1, -1), (1, 1))

BUILTIN_MAPS = ("ring30", "corridor30")
# The largest map, in rows and in columns: larger ones are refused at once (a file too long for one, unread). A
# run's start-up (the route, the optimum's note, the step tables) grows with the cells: seconds at this side.
MAX_MAP_SIDE = 200
_ASCII_CHARS = set("#.S123456789")


class MapError(SettingError):
    """A map that cannot be patrolled; the message names the map and what is wrong."""


@dataclass(frozen=True)
class PatrolMap:
    """A parsed map. ``grid`` is read-only: the env copies it before blocking cells."""

    name: str
    grid: np.ndarray  # (H, W) uint8, 1 = obstacle
    start: Cell
    waypoints: tuple[Cell, ...] = field(default=())  # user waypoints in patrol order, without S


@dataclass(frozen=True)
class Route:
    """The patrol route: ``cells[0] == cells[-1] == start``; ``targets`` index into ``cells``.

    ``targets[-1] == len(cells) - 1`` is the start again (section 3.2: the last target is the start).
    ``hole`` is the obstacle cell whose upward ray defines the winding number of a walk.
    """

    cells: tuple[Cell, ...]
    targets: tuple[int, ...]
    hole: Cell


# --------------------------------------------------------------------------------------------- built-ins


def ring30() -> PatrolMap:
    """Figure 5: a 30x30 grid, black boundary, a closed ring corridor three cells wide round a black core.

    Three cells is the narrowest corridor in which the bonus mu of eq. (7) can be earned at all (its middle
    row is the only place whose 3x3 block holds no obstacle), so every variant of Table 2 differs here.
    """
    grid = np.ones((30, 30), dtype=np.uint8)
    grid[1:29, 1:29] = 0  # corridor: rows/cols 1..3 and 26..28
    grid[4:26, 4:26] = 1  # the inner black ring (core)
    return PatrolMap("ring30", _readonly(grid), start=(2, 14))


def corridor30(seed: int = 0, obstacles: int = 12) -> PatrolMap:
    """Figure 6: the ring's corridor widened to five cells, with obstacles placed at random (seeded).

    Each obstacle is kept only if a closed loop from the start still exists, so the loop is never cut; the
    start's own 3x3 block stays free so the first move is never forced.
    """
    rng = np.random.default_rng(seed)
    grid = np.ones((30, 30), dtype=np.uint8)
    grid[1:29, 1:29] = 0  # corridor: rows/cols 1..5 and 24..28
    grid[6:24, 6:24] = 1
    start = (3, 14)
    free = np.argwhere(grid == 0)
    placed, tries = 0, 0
    while placed < obstacles and tries < 50 * max(obstacles, 1):
        tries += 1
        r, c = (int(v) for v in free[rng.integers(len(free))])
        if grid[r, c] or (abs(r - start[0]) <= 1 and abs(c - start[1]) <= 1):
            continue
        grid[r, c] = 1
        try:
            shortest_loop(grid, start, find_hole(grid, start, "corridor30"), MOVES_4, "corridor30")
        except MapError:
            grid[r, c] = 0
            continue
        placed += 1
    return PatrolMap("corridor30", _readonly(grid), start=start)


# ------------------------------------------------------------------------------------------------- ASCII


def parse_ascii(text: str, name: str) -> PatrolMap:
    """Parse an ASCII map; raise :class:`MapError` naming ``name`` on any malformed input."""
    rows = text.rstrip("\n").split("\n") if text.strip() else []
    rows = [row.rstrip("\r") for row in rows]
    if not rows:
        raise MapError(f"map file {name}: empty; expected rows of '#', '.', 'S' and waypoints '1'..'9'")
    widths = {len(row) for row in rows}
    if len(widths) != 1:
        raise MapError(f"map file {name}: rows of unequal length {sorted(widths)}; every row must be as wide")
    if len(rows) > MAX_MAP_SIDE or len(rows[0]) > MAX_MAP_SIDE:
        raise MapError(_too_large(name, f"{len(rows)} rows x {len(rows[0])} columns"))
    grid = np.zeros((len(rows), len(rows[0])), dtype=np.uint8)
    start: Cell | None = None
    numbered: dict[int, Cell] = {}
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if ch not in _ASCII_CHARS:
                raise MapError(
                    f"map file {name}: unknown character {ch!r} at row {r + 1}, column {c + 1}; "
                    "allowed: '#' obstacle, '.' free, 'S' start, '1'..'9' waypoints"
                )
            if ch == "#":
                grid[r, c] = 1
            elif ch == "S":
                if start is not None:
                    raise MapError(f"map file {name}: more than one 'S'; exactly one start is allowed")
                start = (r, c)
            elif ch.isdigit():
                if int(ch) in numbered:
                    raise MapError(f"map file {name}: waypoint {ch} appears twice")
                numbered[int(ch)] = (r, c)
    if start is None:
        raise MapError(f"map file {name}: no 'S'; exactly one start cell is required")
    order = sorted(numbered)
    if order and order != list(range(1, len(order) + 1)):
        raise MapError(f"map file {name}: waypoints {order} must be numbered 1..{len(order)} without gaps")
    return PatrolMap(name, _readonly(grid), start, tuple(numbered[k] for k in order))


def _too_large(name: str, size: str) -> str:
    return f"map file {name}: {size}, larger than the {MAX_MAP_SIDE} x {MAX_MAP_SIDE} cells allowed (MAX_MAP_SIDE)"


def check_map_spec(spec: str) -> None:
    """Raise :class:`MapError` unless ``spec`` names a built-in map or an existing file (a map file to load)."""
    if spec not in BUILTIN_MAPS and not Path(spec).is_file():
        raise MapError(f"env.map={spec}: no such map file; use ring30, corridor30 or the path of an ASCII map")


def load_map(spec: str, seed: int = 0, obstacles: int = 12) -> PatrolMap:
    """``ring30``, ``corridor30`` or the path of an ASCII map file."""
    if spec == "ring30":
        return ring30()
    if spec == "corridor30":
        return corridor30(seed, obstacles)
    check_map_spec(spec)
    path = Path(spec)
    # rows of MAX_MAP_SIDE cells with CRLF endings and a byte-order mark: anything longer is too large unread
    if path.stat().st_size > MAX_MAP_SIDE * (MAX_MAP_SIDE + 2) + 3:
        raise MapError(_too_large(spec, f"{path.stat().st_size:,} bytes"))
    try:
        text = path.read_text(encoding="utf-8-sig")  # a UTF-8 byte-order mark, as some editors write, is not a cell
    except (OSError, UnicodeDecodeError) as err:
        raise MapError(f"map file {spec}: cannot be read as UTF-8 text ({err.__class__.__name__})") from None
    return parse_ascii(text, str(spec))


# ---------------------------------------------------------------------------------------- the loop route


def find_hole(grid: np.ndarray, start: Cell, name: str) -> Cell:
    """The ring's core: a cell of the largest obstacle component (8-connected) not touching the border.

    8-connected, because neither a 4-move nor a diagonal move without corner cutting can pass between two
    diagonal obstacle cells: such a component is one solid piece the robot must drive round.
    """
    h, w = grid.shape
    if grid[start]:
        raise MapError(f"map {name}: the start {start} is an obstacle")
    seen = np.zeros_like(grid, dtype=bool)
    best: list[Cell] = []
    for r0, c0 in np.argwhere(grid == 1):
        if seen[r0, c0]:
            continue
        comp, touches, queue = [], False, deque([(int(r0), int(c0))])
        seen[r0, c0] = True
        while queue:
            r, c = queue.popleft()
            comp.append((r, c))
            touches |= r in (0, h - 1) or c in (0, w - 1)
            for dr, dc in MOVES_8:
                nr, nc = r + dr, c + dc
                if 0 <= nr < h and 0 <= nc < w and grid[nr, nc] and not seen[nr, nc]:
                    seen[nr, nc] = True
                    queue.append((nr, nc))
        if not touches and len(comp) > len(best):
            best = comp
    if not best:
        raise MapError(f"map {name}: no closed loop: no obstacle core for a route to go round")
    return min(best)


def _bfs(
    grid: np.ndarray, src: Cell, hole: Cell, moves: tuple[Cell, ...], parity_target: int | None, dst: Cell
) -> list[Cell] | None:
    """Shortest walk src -> dst over (cell, winding parity); ``parity_target`` None ignores parity."""
    start_state = (src, 0)
    parent: dict[tuple[Cell, int], tuple[Cell, int] | None] = {start_state: None}
    queue = deque([start_state])
    goal: tuple[Cell, int] | None = None
    while queue:
        cell, par = queue.popleft()
        for move in moves:
            nxt = legal_move(grid, cell, move)
            if nxt is None:
                continue
            npar = par ^ (crossing(cell, nxt, hole) != 0) if parity_target is not None else 0
            state = (nxt, npar)
            if state in parent:
                continue
            parent[state] = (cell, par)
            if nxt == dst and (parity_target is None or npar == parity_target):
                goal = state
                queue.clear()
                break
            queue.append(state)
    if goal is None:
        return None
    path: list[Cell] = []
    node: tuple[Cell, int] | None = goal
    while node is not None:
        path.append(node[0])
        node = parent[node]
    return path[::-1]


def shortest_loop(grid: np.ndarray, start: Cell, hole: Cell, moves: tuple[Cell, ...], name: str) -> list[Cell]:
    """The shortest closed walk start -> start that winds once round ``hole``."""
    path = _bfs(grid, start, hole, moves, parity_target=1, dst=start)
    if path is None:
        raise MapError(f"map {name}: no closed loop the robot can follow from S {start} round the obstacle core")
    return path


def winding(path: list[Cell] | tuple[Cell, ...], hole: Cell) -> int:
    """Winding number of a walk round ``hole`` (a sum of :func:`crossing`)."""
    return sum(crossing(a, b, hole) for a, b in pairwise(path))


def build_route(pmap: PatrolMap, segments: int, moves: tuple[Cell, ...]) -> Route:
    """The route and its targets (section 3.2).

    Without user waypoints, the loop is cut into ``segments`` pieces of equal length along the route and a
    target placed at the end of each; the last target is the start. With waypoints, the route is the chain
    of shortest walks S -> 1 -> 2 -> ... -> S, which must go once round the core.
    """
    hole = find_hole(pmap.grid, pmap.start, pmap.name)
    if not pmap.waypoints:
        cells = shortest_loop(pmap.grid, pmap.start, hole, moves, pmap.name)
        n = len(cells) - 1
        if segments > n:
            raise MapError(f"env.segments={segments}: the loop of map {pmap.name} has only {n} cells")
        targets = tuple(round(k * n / segments) for k in range(1, segments + 1))
        return Route(tuple(cells), targets, hole)
    stops = [pmap.start, *pmap.waypoints, pmap.start]
    cells, ends = [pmap.start], []
    for a, b in pairwise(stops):
        leg = _bfs(pmap.grid, a, hole, moves, parity_target=None, dst=b)
        if leg is None:
            raise MapError(f"map {pmap.name}: waypoint {b} cannot be reached from {a}")
        cells.extend(leg[1:])
        ends.append(len(cells) - 1)
    if abs(winding(cells, hole)) != 1:
        raise MapError(f"map {pmap.name}: the waypoints 1..{len(pmap.waypoints)} do not lead once round the loop")
    return Route(tuple(cells), tuple(ends), hole)


def _readonly(grid: np.ndarray) -> np.ndarray:
    grid.setflags(write=False)
    return grid


def to_ascii(pmap: PatrolMap) -> str:
    """The map as ASCII text (the inverse of :func:`parse_ascii`)."""
    chars = np.where(pmap.grid == 1, "#", ".").astype("<U1")
    chars[pmap.start] = "S"
    for k, cell in enumerate(pmap.waypoints, start=1):
        chars[cell] = str(k)
    return "\n".join("".join(row) for row in chars) + "\n"
