from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


@pytest.fixture
def write_map(tmp_path: Path):
    """Write an ASCII map (a list of rows) to a file and return its path."""

    def _write(rows: list[str] | str, name: str = "map.txt") -> Path:
        path = tmp_path / name
        path.write_text(rows if isinstance(rows, str) else "\n".join(rows) + "\n")
        return path

    return _write


# A 12x9 ring with a corridor 1..2 wide: small, not 30x30, not square (a shape the built-ins never have).
SMALL_RING = [
    "############",
    "#....S.....#",
    "#..........#",
    "#..######..#",
    "#..######..#",
    "#..........#",
    "#..........#",
    "####.....###",
    "############",
]
