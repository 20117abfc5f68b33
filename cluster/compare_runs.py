"""``python cluster/compare_runs.py A/runs.csv B/runs.csv``: two sweeps' runs equal but for their times.

Compares two ``runs.csv`` of ``python -m dqn_patrol.table2`` (e.g. one sweep on Slurm, one local) row by row,
matched by job path relative to the sweep, in every column but the wall times (a name containing ``time`` or
ending in ``_s``). Prints each difference; exit status 0 when there is none, 1 otherwise.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

Runs = dict[str, dict[str, str]]  # job path -> column -> value, as written (no float rounding)


def is_time(column: str) -> bool:
    return "time" in column or column.endswith("_s")


def load(path: Path) -> tuple[list[str], Runs]:
    """The columns but ``job``, and each row by its job, sorted."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = {row.pop("job"): row for row in reader}
    return [c for c in reader.fieldnames or [] if c != "job"], dict(sorted(rows.items()))


def differences(a: tuple[list[str], Runs], b: tuple[list[str], Runs]) -> list[str]:
    (a_columns, a_runs), (b_columns, b_runs) = a, b
    found = []
    if set(a_columns) != set(b_columns):
        found.append(
            f"columns differ: only in A {sorted(set(a_columns) - set(b_columns))}, only in B "
            f"{sorted(set(b_columns) - set(a_columns))}"
        )
    if list(a_runs) != list(b_runs):
        found.append(
            f"jobs differ: only in A {sorted(set(a_runs) - set(b_runs))}, only in B {sorted(set(b_runs) - set(a_runs))}"
        )
    columns = [c for c in a_columns if c in b_columns and not is_time(c)]
    for job in (j for j in a_runs if j in b_runs):
        for c in columns:
            if a_runs[job][c] != b_runs[job][c]:
                found.append(f"{job}: {c}: {a_runs[job][c]!r} != {b_runs[job][c]!r}")
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.splitlines()[0], file=sys.stderr)
        return 2
    a, b = (load(Path(p)) for p in argv)
    found = differences(a, b)
    compared = [c for c in a[0] if c in b[0] and not is_time(c)]
    skipped = [c for c in a[0] if is_time(c)]
    for line in found:
        print(line)
    verdict = "identical" if not found else f"{len(found)} differences"
    print(f"{len(a[1])} runs x {len(compared)} columns compared (skipped: {', '.join(skipped)}): {verdict}")
    return 0 if not found else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
