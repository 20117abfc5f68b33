"""``python -m dqn_patrol.table2 SWEEP_DIR [--out DIR]``: Table 2 and the claims of section 4.3 from a sweep.

Reads every Hydra job under ``SWEEP_DIR`` (any depth) and writes ``runs.csv``, ``report.json``, ``table2.md`` and
the figures into ``--out`` (default ``experiments/table2``); the work is done by :mod:`dqn_patrol.analysis`. Exits 0
when at least one job finished (failed jobs are reported, not fatal), 1 with a one-line error otherwise.
``python -m dqn_patrol.table2 --check DIR`` rebuilds DIR's table2.md from its runs.csv and report.json alone and
exits 1 where it differs from the one there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dqn_patrol.analysis.aggregate import aggregate
from dqn_patrol.analysis.claims import verdict
from dqn_patrol.analysis.jobs import group_label
from dqn_patrol.analysis.stats import RESAMPLES, bootstrap_mean, bootstrap_ratio
from dqn_patrol.analysis.sweep import load_sweep, relative

# The names this module offered before the analysis package held them.
__all__ = ["aggregate", "bootstrap_mean", "bootstrap_ratio", "group_label", "load_sweep", "main", "verdict"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.table2", description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, nargs="?", help="a multirun sweep dir (searched at any depth)")
    parser.add_argument("--check", type=Path, default=None, help="rebuild DIR/table2.md from DIR/runs.csv; compare")
    parser.add_argument("--out", type=Path, default=Path("experiments/table2"), help="output dir")
    parser.add_argument("--resamples", type=int, default=RESAMPLES, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    args = parser.parse_args(argv)
    if args.check is not None:
        check(args.check)
        return
    if args.sweep is None:  # one line, as every bad input gets (argparse's own would add its usage text)
        print("error: give a sweep dir, or --check DIR (python -m dqn_patrol.table2 --help)", file=sys.stderr)
        sys.exit(2)
    try:
        jobs = aggregate(args.sweep, args.out, args.resamples, args.seed)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    failed = [j for j in jobs if not j.finished]
    for j in failed:
        print(f"failed job: {relative(j.path, args.sweep)} ({' '.join(j.overrides)}): {j.reason}", file=sys.stderr)
    print(f"{len(jobs) - len(failed)} runs finished, {len(failed)} failed; wrote {args.out / 'table2.md'}")


def check(out: Path) -> None:
    """Rebuild ``out``/table2.md from its per-run file; one line saying whether it is the one there."""
    from dqn_patrol.analysis.aggregate import rebuild

    try:
        text, committed = rebuild(out), (out / "table2.md").read_text()
    except (OSError, ValueError, KeyError) as err:
        print(f"error: {out}: cannot rebuild table2.md ({' '.join(str(err).split())})", file=sys.stderr)
        sys.exit(1)
    if text != committed:
        print(f"error: {out}/table2.md differs from the one its runs.csv gives", file=sys.stderr)
        sys.exit(1)
    print(f"{out}/table2.md: every number rebuilt from runs.csv and report.json, equal")


if __name__ == "__main__":
    main()
