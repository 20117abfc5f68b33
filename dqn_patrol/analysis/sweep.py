"""Reading a sweep dir into :class:`~dqn_patrol.analysis.jobs.Job` rows, failed jobs included.

Hydra job dirs are those holding ``.hydra/``, run dirs those holding ``metrics.json`` (a batched ``train.num_seeds``
job holds one per seed below it), at any depth. A job with no ``metrics.json`` at or below it is a failed job: it
is kept, with its overrides and why, never dropped.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dqn_patrol.analysis.jobs import Job, derive, group_label

METRICS_FILE = "metrics.json"
LOSSES_FILE = "losses.npy"


def relative(path: Path, root: Path) -> str:
    """``path`` as shown in the outputs: relative to the sweep dir where it lies below it."""
    try:
        return str(path.relative_to(root)) or "."
    except ValueError:
        return str(path)


def _read_hydra(job_dir: Path) -> tuple[list[str], dict[str, Any]]:
    """The overrides and the (unresolved) config Hydra saved for a job; empty where unreadable."""
    overrides: list[str] = []
    config: dict[str, Any] = {}
    with contextlib.suppress(OSError, yaml.YAMLError):
        overrides = [str(o) for o in yaml.safe_load((job_dir / ".hydra" / "overrides.yaml").read_text()) or []]
    with contextlib.suppress(OSError, yaml.YAMLError):
        loaded = yaml.safe_load((job_dir / ".hydra" / "config.yaml").read_text())
        config = loaded if isinstance(loaded, dict) else {}
    return overrides, config


def _int_or_none(x: Any) -> int | None:
    return x if isinstance(x, int) and not isinstance(x, bool) else None


def _walk(sweep: Path) -> tuple[list[Path], list[Path]]:
    """(Hydra job dirs, run dirs) under ``sweep``, skipping hidden dirs (.hydra, .submitit) and tb/."""
    hydra_dirs, run_dirs = [], []
    for dirpath, dirnames, filenames in os.walk(sweep):
        here = Path(dirpath)
        if ".hydra" in dirnames:
            hydra_dirs.append(here)
        if METRICS_FILE in filenames:
            run_dirs.append(here)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "tb")
    return sorted(hydra_dirs), sorted(run_dirs)


def _nearest_hydra(run_dir: Path, hydra_dirs: set[Path], sweep: Path) -> Path | None:
    for d in (run_dir, *run_dir.parents):
        if d in hydra_dirs:
            return d
        if d == sweep:
            break
    return None


def _failed(path: Path, overrides: list[str], config: dict[str, Any], reason: str) -> Job:
    variant = (config.get("variant") or {}).get("name")
    seed = _int_or_none(config.get("seed"))
    return Job(path=path, overrides=overrides, variant=variant, seed=seed, reason=reason)


def _read_run(run_dir: Path, overrides: list[str], config: dict[str, Any]) -> Job:
    """A run dir as a finished run, or as a failed job where its metrics.json cannot be read."""
    try:
        metrics = json.loads((run_dir / METRICS_FILE).read_text())
        if not isinstance(metrics, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as err:
        return _failed(run_dir, overrides, config, f"unreadable {METRICS_FILE} ({err})")
    job = Job(
        path=run_dir,
        overrides=overrides,
        variant=metrics.get("variant") or (config.get("variant") or {}).get("name"),
        seed=_int_or_none(metrics.get("seed")),
        metrics=metrics,
        max_env_steps=_int_or_none((config.get("train") or {}).get("max_env_steps")),
    )
    try:
        job.losses = np.load(run_dir / LOSSES_FILE).astype(np.float64)
    except (OSError, ValueError):
        job.reason = f"no readable {LOSSES_FILE}: convergence not computed"
    derive(job)
    return job


def load_sweep(sweep: Path) -> list[Job]:
    """Every run and every failed job under ``sweep``, in path order."""
    hydra_dirs, run_dirs = _walk(sweep)
    hydra_set = set(hydra_dirs)
    jobs: list[Job] = []
    covered: set[Path] = set()
    for run_dir in run_dirs:
        hdir = _nearest_hydra(run_dir, hydra_set, sweep)
        overrides, config = _read_hydra(hdir) if hdir else ([], {})
        if hdir:
            covered.add(hdir)
        jobs.append(_read_run(run_dir, overrides, config))
    for hdir in hydra_dirs:
        if hdir not in covered:
            overrides, config = _read_hydra(hdir)
            why = f"no {METRICS_FILE}"
            if (hdir / "checkpoint.pt").exists():
                why += " (a checkpoint.pt: killed or still running)"
            jobs.append(_failed(hdir, overrides, config, why))
    for job in jobs:
        job.group = group_label(job.variant, job.overrides)
    return sorted(jobs, key=lambda j: str(j.path))
