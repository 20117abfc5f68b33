"""Per-run files (``runs.csv``): rows of values written as CSV and read back typed as they were written.

Every committed report is rebuilt from such a file, so the round trip must be exact: None is written as an empty
cell, and a cell is read back as None, a bool, an int, a float (whose ``str`` Python writes exactly), else text.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any


def typed(text: str) -> Any:
    """A cell back as the value written: "" None, True/False bools, then ints, floats, else text."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def write_rows(path: Path, fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """One line per row, the ``fields`` in order (a missing or None value as an empty cell)."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(fields)
        for row in rows:
            writer.writerow(["" if row.get(k) is None else row[k] for k in fields])


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a file :func:`write_rows` wrote, each cell :func:`typed`."""
    with path.open(newline="") as fh:
        return [{k: typed(v) for k, v in row.items()} for row in csv.DictReader(fh)]
