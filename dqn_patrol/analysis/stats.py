"""Statistics, as pure functions of arrays: seeded percentile-bootstrap intervals, per-column quantiles and the
exact (Clopper-Pearson) interval of a proportion."""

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


def _binom_tail(k: int, n: int, p: float, upper: bool) -> float:
    """P(X >= k) (upper) or P(X <= k) for X ~ Binomial(n, p)."""
    ks = range(k, n + 1) if upper else range(k + 1)
    return sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in ks)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact binomial interval for k successes in n trials (by bisection on the binomial tails)."""
    alpha = 1 - level

    def solve(f: object, lo: float = 0.0, hi: float = 1.0) -> float:
        for _ in range(100):
            mid = (lo + hi) / 2
            if f(mid):  # type: ignore[operator]
                hi = mid
            else:
                lo = mid
        return (lo + hi) / 2

    low = 0.0 if k == 0 else solve(lambda p: _binom_tail(k, n, p, upper=True) >= alpha / 2)
    high = 1.0 if k == n else solve(lambda p: _binom_tail(k, n, p, upper=False) <= alpha / 2)
    return low, high
