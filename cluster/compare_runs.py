"""``python cluster/compare_runs.py A/runs.csv B/runs.csv``: two sweeps' runs equal but for their times.

Compares two ``runs.csv`` of ``python -m dqn_patrol.table2`` (e.g. one sweep on Slurm, one local) row by row,
matched by job path relative to the sweep, in every column but the wall times (a name containing ``time`` or
ending in ``_s``). Prints each difference; exit status 0 when there is none, 1 otherwise.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd


def is_time(column: str) -> bool:
    return "time" in column or column.endswith("_s")


def load(path: Path) -> pd.DataFrame:
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)  # compared as written, no float rounding
    return frame.set_index("job").sort_index()


def differences(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    found = []
    if set(a.columns) != set(b.columns):
        found.append(
            f"columns differ: only in A {sorted(set(a.columns) - set(b.columns))}, only in B "
            f"{sorted(set(b.columns) - set(a.columns))}"
        )
    if list(a.index) != list(b.index):
        found.append(
            f"jobs differ: only in A {sorted(set(a.index) - set(b.index))}, only in B "
            f"{sorted(set(b.index) - set(a.index))}"
        )
    columns = [c for c in a.columns if c in b.columns and not is_time(c)]
    for job in a.index.intersection(b.index):
        for c in columns:
            if a.at[job, c] != b.at[job, c]:
                found.append(f"{job}: {c}: {a.at[job, c]!r} != {b.at[job, c]!r}")
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.splitlines()[0], file=sys.stderr)
        return 2
    a, b = (load(Path(p)) for p in argv)
    found = differences(a, b)
    compared = [c for c in a.columns if c in b.columns and not is_time(c)]
    skipped = [c for c in a.columns if is_time(c)]
    for line in found:
        print(line)
    verdict = "identical" if not found else f"{len(found)} differences"
    print(f"{len(a)} runs x {len(compared)} columns compared (skipped: {', '.join(skipped)}): {verdict}")
    return 0 if not found else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
