"""One sweep in, every output out: ``runs.csv``, ``table2.md``, ``loss_curves.png``, ``metrics.png`` and
``route.png``, each written beside itself then renamed, so that a reader never sees half a file."""

from __future__ import annotations

import json
import os
from pathlib import Path

from dqn_patrol.analysis.figures import plot_loss_curves, plot_metrics
from dqn_patrol.analysis.jobs import Job, ordered_groups
from dqn_patrol.analysis.report import jobs_from_runs_csv, runs_csv, slurm_states, table2_markdown
from dqn_patrol.analysis.route import draw_route
from dqn_patrol.analysis.stats import RESAMPLES
from dqn_patrol.analysis.sweep import METRICS_FILE, load_sweep, relative


def atomic_bytes(path: Path, data: bytes) -> None:
    """Write ``path`` whole or not at all: a temporary file of this process beside it, then a rename; a failed
    write leaves no temporary file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _columns(jobs: list[Job]) -> list[str]:
    """The finished groups in Table 2's order, then the groups in which every job failed."""
    finished = {j.group for j in jobs if j.finished}
    return ordered_groups([j for j in jobs if j.finished]) + sorted({j.group for j in jobs} - finished)


def aggregate(sweep: Path, out: Path, resamples: int = RESAMPLES, seed: int = 0) -> list[Job]:
    """Read the sweep and write every output; raises ``FileNotFoundError`` when no job finished."""
    jobs = load_sweep(sweep) if sweep.is_dir() else []
    if not any(j.finished for j in jobs):
        n = len(jobs)
        raise FileNotFoundError(
            f"no finished job under {sweep} ({n} job dir{'s' * (n != 1)} found, none holding {METRICS_FILE})"
        )
    out.mkdir(parents=True, exist_ok=True)
    groups = _columns(jobs)
    atomic_bytes(out / "runs.csv", runs_csv(jobs, sweep).encode())
    plot_loss_curves(jobs, groups, out / "loss_curves.png")
    plot_metrics(jobs, groups, out / "metrics.png", resamples, seed)
    route = draw_route(jobs, out / "route.png", sweep)
    if route.startswith("not drawn"):
        (out / "route.png").unlink(missing_ok=True)  # never leave an older sweep's route beside this table
    # What table2.md says that is not a run's number: the sweep it read, the bootstrap's settings, the route drawn
    # and the jobs' Slurm states.
    slurm = slurm_states(sweep)
    inputs = {
        "sweep": str(sweep), "resamples": resamples, "seed": seed, "route": route,
        "slurm": {relative(d, sweep): state for d, state in slurm.items()},
    }  # fmt: skip
    atomic_bytes(out / REPORT_INPUTS, (json.dumps(inputs, indent=1) + "\n").encode())
    atomic_bytes(out / "table2.md", table2_markdown(jobs, groups, sweep, resamples, seed, route, slurm).encode())
    return jobs


REPORT_INPUTS = "report.json"


def rebuild(out: Path) -> str:
    """table2.md from ``out``'s runs.csv and report.json alone (no run dir): the test that every number of the
    committed table2.md comes from the committed per-run file."""
    inputs = json.loads((out / REPORT_INPUTS).read_text())
    sweep = Path(inputs["sweep"])
    jobs = jobs_from_runs_csv((out / "runs.csv").read_text(), sweep)
    slurm = {sweep / d: state for d, state in inputs.get("slurm", {}).items()}
    return table2_markdown(jobs, _columns(jobs), sweep, inputs["resamples"], inputs["seed"], inputs["route"], slurm)
