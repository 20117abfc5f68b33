"""Reading a sweep dir into :class:`~dqn_patrol.analysis.jobs.Job` rows, failed jobs included.

Hydra job dirs are those holding ``.hydra/``, run dirs those holding ``metrics.json`` (a batched ``train.num_seeds``
job holds one per seed below it), at any depth. Every run a job was to produce is in the result: a run without
``metrics.json`` (a job that failed, or one seed of a batch that diverged or was killed) is a failed run, kept
with its overrides and why, never dropped; a failed batch of K seeds is K failed runs.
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


def _expected_runs(job_dir: Path, config: dict[str, Any]) -> list[tuple[Path, int | None]]:
    """The run dirs (and seeds) a job was to write: itself, or ``seed{s}/`` for each seed of a batch."""
    train = config.get("train") or {}
    k, seed = _int_or_none(train.get("num_seeds")), _int_or_none(config.get("seed"))
    if k is None or k <= 1 or seed is None:
        return [(job_dir, seed)]
    return [(job_dir / f"seed{seed + i}", seed + i) for i in range(k)]


def load_sweep(sweep: Path) -> list[Job]:
    """Every run and every failed job under ``sweep``, in path order."""
    hydra_dirs, run_dirs = _walk(sweep)
    hydra_set = set(hydra_dirs)
    jobs: list[Job] = []
    for run_dir in run_dirs:
        hdir = _nearest_hydra(run_dir, hydra_set, sweep)
        overrides, config = _read_hydra(hdir) if hdir else ([], {})
        jobs.append(_read_run(run_dir, overrides, config))
    found = {job.path for job in jobs}
    for hdir in hydra_dirs:
        overrides, config = _read_hydra(hdir)
        for run_dir, seed in _expected_runs(hdir, config):
            if run_dir in found:
                continue
            why = f"no {METRICS_FILE}"
            with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
                why = str(json.loads((run_dir / "failed.json").read_text())["reason"])  # e.g. diverged at step N
            if why.startswith("no ") and (hdir / "checkpoint.pt").exists():
                why += " (a checkpoint.pt: killed or still running)"
            elif why.startswith("no ") and run_dir != hdir:
                why += f" for seed {seed} of a batch of {len(_expected_runs(hdir, config))} (diverged or killed)"
            failed = _failed(run_dir, overrides, config, why)
            failed.seed = seed if seed is not None else failed.seed
            jobs.append(failed)
    for job in jobs:
        job.group = group_label(job.variant, job.overrides)
    return sorted(jobs, key=lambda j: str(j.path))
