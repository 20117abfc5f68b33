"""Statistics, as pure functions of arrays: seeded percentile-bootstrap intervals and per-column quantiles."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

RESAMPLES = 10_000
CI_LEVEL = 0.95


def percentile_ci(samples: np.ndarray, level: float = CI_LEVEL) -> tuple[float, float]:
    """The central ``level`` interval of the finite ``samples``; NaNs where there are none."""
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return (math.nan, math.nan)
    alpha = (1.0 - level) / 2
    lo, hi = np.quantile(samples, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def bootstrap_mean(
    values: Sequence[float], *, resamples: int = RESAMPLES, seed: int = 0
) -> tuple[float, tuple[float, float] | None]:
    """The mean and its 95% percentile-bootstrap interval (``None`` with fewer than 2 values)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return math.nan, None
    if x.size < 2:
        return float(x.mean()), None
    idx = np.random.default_rng(seed).integers(0, x.size, size=(resamples, x.size))
    return float(x.mean()), percentile_ci(x[idx].mean(axis=1))


def bootstrap_ratio(
    num: Sequence[float], den: Sequence[float], *, resamples: int = RESAMPLES, seed: int = 0
) -> tuple[float, tuple[float, float] | None]:
    """mean(num) / mean(den) and its interval, the two groups resampled independently (runs are independent)."""
    a, b = np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64)
    if a.size == 0 or b.size == 0 or b.mean() == 0:
        return math.nan, None
    point = float(a.mean() / b.mean())
    if a.size < 2 or b.size < 2:
        return point, None
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, a.size, size=(resamples, a.size))].mean(axis=1)
    mb = b[rng.integers(0, b.size, size=(resamples, b.size))].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return point, percentile_ci(ma / mb)


def column_quantiles(mat: np.ndarray, qs: Sequence[float]) -> list[np.ndarray]:
    """``np.nanquantile(mat, q, axis=0)`` (linear interpolation) for each q, vectorised: NaN marks a run that
    has ended; every column must hold at least one finite value."""
    srt = np.sort(mat, axis=0)  # NaN sorts last
    n = np.isfinite(mat).sum(axis=0)
    cols = np.arange(mat.shape[1])
    out = []
    for q in qs:
        pos = (n - 1) * q
        lo = np.floor(pos).astype(int)
        hi = np.minimum(lo + 1, n - 1)
        frac = pos - lo
        out.append(srt[lo, cols] * (1 - frac) + srt[hi, cols] * frac)
    return out
