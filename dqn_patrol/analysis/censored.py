"""Times to an event (learning steps to the first greedy loop) when runs may be right-censored: a run that never
completes is recorded at its censoring time (its budget) with ``observed = False``. Pure functions of arrays: the
Kaplan-Meier curve and its quantiles, the interquartile mean with what the censoring leaves open, the
probability of improvement with its stratified-bootstrap interval, and an equivalence test of two arms' Kaplan-Meier
medians."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from dqn_patrol.analysis.stats import CI_LEVEL, RESAMPLES, Equivalence, stratified_bootstrap_ci


def _times(times: ArrayLike, observed: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    t, e = np.asarray(times, dtype=np.float64), np.asarray(observed, dtype=bool)
    if t.shape != e.shape or t.ndim != 1:
        raise ValueError(f"times and observed need one value per run each, got shapes {t.shape} and {e.shape}")
    return t, e


def kaplan_meier(times: ArrayLike, observed: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The Kaplan-Meier estimate of the survival function S(t) = P(T > t) (Kaplan & Meier 1958, JASA 53:457):
    ``(event_times, survival)``, the distinct observed times t_j in increasing order and
    ``S(t_j) = prod_{i <= j} (1 - d_i / n_i)``, the value just after t_j (S is a right-continuous step function,
    1 before the first event time). d_i runs end at t_i, n_i are still at risk there (time >= t_i): a run censored
    at t_i counts as at risk at t_i, the usual convention that censoring follows a tied event (Klein &
    Moeschberger 2003, Survival Analysis, sec. 4.2). Without censoring S is the empirical survival function."""
    t, e = _times(times, observed)
    event_times = np.unique(t[e])
    at_risk = (t[None, :] >= event_times[:, None]).sum(axis=1)
    deaths = (e[None, :] & (t[None, :] == event_times[:, None])).sum(axis=1)
    return event_times, np.cumprod(1.0 - deaths / at_risk)


def km_quantile(times: ArrayLike, observed: ArrayLike, q: float) -> float | None:
    """The Kaplan-Meier q-quantile: the first event time t with ``S(t) <= 1 - q`` (to 1e-12, for the rounding of
    the product; Klein & Moeschberger 2003, sec. 4.5), ``None`` when S never falls that far (the censored runs
    hold the quantile). Without censoring this is ``np.quantile(times, q, method="inverted_cdf")``. R's ``survfit``
    differs only where S equals 1 - q exactly on a step: it takes the midpoint to the next event time, this the
    step's start."""
    event_times, survival = kaplan_meier(times, observed)
    hit = np.flatnonzero(survival <= 1.0 - q + 1e-12)
    return float(event_times[hit[0]]) if hit.size else None


def km_median(times: ArrayLike, observed: ArrayLike) -> float | None:
    """The Kaplan-Meier median: the first event time with ``S(t) <= 0.5`` (:func:`km_quantile`), or ``None``."""
    return km_quantile(times, observed, 0.5)


class CensoredIQM(NamedTuple):
    value: float
    """The interquartile mean, censored times entered at their censoring time."""
    n_censored_inside: int
    """Censored times that were not trimmed off the top (inside the middle window, or below it)."""

    @property
    def lower_bound(self) -> bool:
        """True when the censoring leaves the IQM open: it is then only a lower bound on the uncensored one."""
        return self.n_censored_inside > 0


def censored_iqm(times: ArrayLike, observed: ArrayLike) -> CensoredIQM:
    """The interquartile mean of Agarwal et al. 2021 (:func:`~dqn_patrol.analysis.stats.iqm`: cut ``int(n / 4)``
    sorted values from each end, as ``scipy.stats.trim_mean(x, 0.25)``) with censored runs at their censoring time,
    and how many of those the trimming kept. A trimmed mean never decreases when a value grows, so the true IQM is
    at least ``value``; it equals it whatever the censored runs' true times whenever every censored time sits in
    the trimmed top quarter (ties with observed times are broken with the censored one higher), since growing a
    top value leaves the middle unchanged. Otherwise (``n_censored_inside > 0``) ``value`` is only a lower bound.
    With one budget for all runs the censored times are the largest, and the count is those in the middle 50%."""
    t, e = _times(times, observed)
    if t.size == 0:
        raise ValueError("no runs")
    order = np.lexsort((~e, t))  # by time, a censored run after an observed one at the same time
    cut = int(0.25 * t.size)
    kept = order[: t.size - cut]
    return CensoredIQM(float(t[order[cut : t.size - cut]].mean()), int((~e[kept]).sum()))


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X < Y) + P(X = Y) / 2 for a run X of arm x and a run Y of arm y, over all n * m pairs: the Mann-Whitney
    U statistic divided by n * m (Mann & Whitney 1947, Ann. Math. Stat. 18:50), Agarwal et al. 2021's probability
    of improvement with lower (fewer learning steps) better. Censored times enter at their censoring time, so with
    one budget a censored run loses to every completed one of the other arm and ties every censored one."""
    a, b = np.asarray(x, dtype=np.float64), np.sort(np.asarray(y, dtype=np.float64))
    if a.size == 0 or b.size == 0:
        raise ValueError("both arms need runs")
    le, lt = np.searchsorted(b, a, side="right"), np.searchsorted(b, a, side="left")
    return float(((b.size - le) + 0.5 * (le - lt)).sum() / (a.size * b.size))


def censored_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(a run of x reaches the event before a run of y), ties and undecidable pairs counted half, over all n * m
    pairs of (time, observed) rows: Gehan's (1965, Biometrika 52:203) scoring of the generalised Wilcoxon test,
    here as a probability. A pair is decided when the earlier time is an observed event (a censored run had not
    reached it by its own end, which came later); a pair whose earlier time is censored, or two censored runs, is
    undecidable. With one budget for every run it differs from :func:`probability_of_improvement` of the times (the
    censored ones at the budget) only where an event falls on the budget's last step."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        raise ValueError("both arms need runs")
    ta, ea = a[:, 0][:, None], a[:, 1][:, None] > 0
    tb, eb = b[:, 0][None, :], b[:, 1][None, :] > 0
    wins = ea & ((ta < tb) | ((ta == tb) & ~eb))  # x's event first (at a tie, before y's censoring)
    losses = eb & ((tb < ta) | ((ta == tb) & ~ea))
    return float((wins.sum() + 0.5 * (wins.size - wins.sum() - losses.sum())) / wins.size)


def gehan_test(x: ArrayLike, y: ArrayLike, *, resamples: int = RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """One-sided p values that x's runs reach the event sooner than y's, and later: a permutation test (Monte
    Carlo, ``resamples`` shuffles of the pooled (time, observed) rows between the arms) of Gehan's score,
    :func:`censored_improvement`. Exact under censoring in both arms, where a ratio of times bounds nothing."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    observed = censored_improvement(a, b)
    rows, n = np.concatenate([a, b]), len(a)
    rng = np.random.default_rng(seed)
    null = np.empty(resamples)
    for i in range(resamples):
        perm = rng.permutation(len(rows))
        null[i] = censored_improvement(rows[perm[:n]], rows[perm[n:]])
    eps = 1e-12  # the score is a multiple of 1 / (2 n m): equal scores compare equal despite rounding
    sooner = (1 + int((null >= observed - eps).sum())) / (resamples + 1)
    later = (1 + int((null <= observed + eps).sum())) / (resamples + 1)
    return sooner, later


def probability_of_improvement_ci(
    x: ArrayLike, y: ArrayLike, *, level: float = CI_LEVEL, resamples: int = RESAMPLES, seed: int = 0
) -> tuple[float, tuple[float, float] | None]:
    """:func:`probability_of_improvement` and its stratified-bootstrap interval (runs resampled within each arm,
    Agarwal et al. 2021; :func:`~dqn_patrol.analysis.stats.stratified_bootstrap_ci`)."""
    return stratified_bootstrap_ci([x, y], probability_of_improvement, level=level, resamples=resamples, seed=seed)


def _median_or_inf(times: np.ndarray, observed: np.ndarray) -> float:
    m = km_median(times, observed)
    return math.inf if m is None else m


def km_median_ratio_tost(
    x: tuple[ArrayLike, ArrayLike],
    y: tuple[ArrayLike, ArrayLike],
    margin: tuple[float, float],
    *,
    alpha: float = 0.05,
    resamples: int = RESAMPLES,
    seed: int = 0,
) -> Equivalence:
    """TOST of the ratio of Kaplan-Meier medians, arm x's over arm y's (each arm ``(times, observed)``), against
    ``margin = (low, high)``, by the stratified percentile bootstrap (runs resampled within each arm, Agarwal et
    al. 2021): ``p_low`` is the share of resampled ratios <= low, ``p_high`` the share >= high, and the interval
    holds the resampled ratios' ``alpha`` and ``1 - alpha`` quantiles (order statistics, ``inverted_cdf``).

    A median that the censored runs hold (:func:`km_median` is None) is infinite; a ratio of two such is unknown
    and counts against both claims: as <= low and >= high in the p-values, at 0 for the lower end of the
    interval and at infinity for the upper one."""
    (tx, ex), (ty, ey) = _times(*x), _times(*y)
    low, high = margin
    if not 0 < low < high or not 0 < alpha < 0.5:
        raise ValueError(f"margin={margin}, alpha={alpha}: need 0 < low < high and 0 < alpha < 0.5")
    if tx.size < 2 or ty.size < 2:
        raise ValueError(f"each arm needs at least 2 runs, got {tx.size} and {ty.size}")

    def ratio(mx: float, my: float) -> float:
        if math.isinf(mx) and math.isinf(my):
            return math.nan
        return mx / my if my > 0 else math.inf

    point = ratio(_median_or_inf(tx, ex), _median_or_inf(ty, ey))
    rng = np.random.default_rng(seed)
    ix = rng.integers(0, tx.size, size=(resamples, tx.size))
    iy = rng.integers(0, ty.size, size=(resamples, ty.size))
    r = np.array(
        [ratio(_median_or_inf(tx[a], ex[a]), _median_or_inf(ty[b], ey[b])) for a, b in zip(ix, iy, strict=True)]
    )
    unknown = np.isnan(r)
    lo = float(np.quantile(np.where(unknown, 0.0, r), alpha, method="inverted_cdf"))
    hi = float(np.quantile(np.where(unknown, math.inf, r), 1.0 - alpha, method="inverted_cdf"))
    return Equivalence(
        estimate=point,
        interval=(lo, hi),
        margin=(low, high),
        p_low=float(np.mean(unknown | (r <= low))),
        p_high=float(np.mean(unknown | (r >= high))),
        alpha=alpha,
    )
