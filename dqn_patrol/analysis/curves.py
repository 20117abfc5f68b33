"""Learning curves of a group of runs: a run's TensorBoard scalars read back (env step -> value), and the IQM of a
group's curves at each env step with its stratified-bootstrap band (Agarwal et al. 2021, as the tables' figures)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dqn_patrol.analysis.stats import iqm, stratified_bootstrap_ci
from dqn_patrol.run.record import EVENTS, events_dir

CURVE_RESAMPLES = 2000  # per point of a curve's band (the tables use stats.RESAMPLES)


def scalar_curves(run_dir: Path, prefix: str = "") -> dict[str, dict[int, float]]:
    """Every scalar of ``run_dir``'s event files whose tag starts with ``prefix``: tag -> {env step: value}. A step
    written twice (a resumed run's event files) keeps the later file's value. Event files are protocol buffers,
    read as data: nothing in them runs."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    curves: dict[str, dict[int, float]] = {}
    for f in sorted(events_dir(run_dir).glob(EVENTS)):
        for event in EventFileLoader(str(f)).Load():
            for v in event.summary.value:
                if v.tag.startswith(prefix):
                    value = v.tensor.float_val[0] if v.HasField("tensor") else v.simple_value
                    curves.setdefault(v.tag, {})[int(event.step)] = float(value)
    return curves


def event_points(run_dir: Path) -> list[tuple[str, int]]:
    """Every (tag, env step) of ``run_dir``'s event files as written, repeats included: what any reader of the
    files (not only TensorBoard, which hides a resumed run's purged points) sees."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    return [
        (v.tag, int(e.step))
        for f in sorted(events_dir(run_dir).glob(EVENTS))
        for e in EventFileLoader(str(f)).Load()
        for v in e.summary.value
    ]


def iqm_band(
    curves: Sequence[dict[int, float]], resamples: int = CURVE_RESAMPLES, seed: int = 0
) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, IQM, band low, band high) over ``curves`` at the env steps every curve has; the band is the
    95% stratified-bootstrap interval over runs (the IQM itself where there is one run)."""
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    mat = np.array([[c[s] for s in steps] for c in curves], dtype=np.float64).reshape(len(curves), len(steps))
    mid, lo, hi = (np.empty(len(steps)) for _ in range(3))
    for j in range(len(steps)):
        point, ci = stratified_bootstrap_ci([mat[:, j]], iqm, resamples=resamples, seed=seed)
        mid[j], (lo[j], hi[j]) = point, ci if ci else (point, point)
    return steps, mid, lo, hi
