"""``python -m dqn_patrol.compare SWEEP_DIR... [--out DIR]``: any sweeps' runs side by side.

Reads every run under the sweep dirs (any depth: a ``-m`` multirun, a batch of seeds, single runs), groups them by
the overrides that change what is trained, and writes ``compare.md`` (each measure's IQM with its interval, the
probability of improvement between groups), ``runs.csv`` (one row per run) and ``curves.png`` (IQM and interval
against env steps) into ``--out`` (default ``SWEEP_DIR/compare`` of the first). The work is done by
:mod:`dqn_patrol.analysis.compare`. Exit 0 when a run finished, 2 with a one-line error otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dqn_patrol.analysis.aggregate import atomic_bytes
from dqn_patrol.analysis.compare import curves_figure, groups_in_order, load, report, runs_csv
from dqn_patrol.analysis.curves import CURVE_RESAMPLES
from dqn_patrol.analysis.figures import save_figure
from dqn_patrol.analysis.stats import RESAMPLES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.compare", description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", type=Path, nargs="+", metavar="SWEEP_DIR", help="dirs holding runs (any depth)")
    parser.add_argument("--out", type=Path, help="output dir (default: SWEEP_DIR/compare of the first)")
    parser.add_argument("--resamples", type=int, default=RESAMPLES, help="bootstrap resamples of the tables")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    args = parser.parse_args(argv)
    for sweep in args.sweeps:
        if not sweep.is_dir():
            return _fail(f"{sweep} is not a directory: give the dir of a sweep or run (multirun/..., outputs/...)")
    if args.resamples < 1:
        return _fail(f"--resamples {args.resamples}: give at least 1")
    jobs = load(args.sweeps)
    if not any(j.finished for j in jobs):
        where = ", ".join(str(s) for s in args.sweeps)
        return _fail(f"no finished run under {where} (no metrics.json found in {len(jobs)} job dirs)")
    out = args.out or args.sweeps[0] / "compare"
    # everything computed before the first file is written; each file whole or not at all
    fig = curves_figure(jobs, resamples=min(args.resamples, CURVE_RESAMPLES), seed=args.seed)
    text = report(jobs, args.sweeps, args.resamples, args.seed, curves=fig is not None).encode()
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_bytes(out / "runs.csv", runs_csv(jobs).encode())
        if fig is not None:
            save_figure(fig, out / "curves.png")
        else:
            (out / "curves.png").unlink(missing_ok=True)  # never an older comparison's figure beside this one
        atomic_bytes(out / "compare.md", text)
    except OSError as err:
        return _fail(f"could not write to {out}: {err.strerror or err}")
    groups = groups_in_order(jobs)
    done = sum(j.finished for j in jobs)
    print(f"{done} runs in {len(groups)} groups ({len(jobs) - done} failed); wrote {out / 'compare.md'}")
    return 0


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
