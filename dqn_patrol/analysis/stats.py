"""Statistics, as pure functions of arrays: seeded percentile-bootstrap intervals (independent, stratified, paired),
per-column quantiles, the interquartile mean, intervals and tests of proportions (Clopper-Pearson, Wilson, Fisher,
Newcombe's interval of a difference and its equivalence test) and exact paired tests (sign, Wilcoxon
signed-rank). Times that may be right-censored: ``censored``."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from statistics import NormalDist
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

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


def binomial_p(k: int, n: int, p0: float, alternative: str) -> float:
    """The exact one-sided binomial test of k successes in n trials against the rate p0: P(X <= k) for
    ``alternative="less"`` (the rate is below p0), P(X >= k) for ``"greater"``; X ~ Binomial(n, p0). It rejects at
    alpha exactly where the one-sided ``1 - alpha`` Clopper-Pearson bound clears p0."""
    if alternative not in ("less", "greater") or n < 1 or not 0 <= k <= n or not 0 <= p0 <= 1:
        raise ValueError(f"binomial_p({k}, {n}, {p0}, {alternative!r}): need 0 <= k <= n, n >= 1, p0 in [0, 1]")
    return min(1.0, _binom_tail(k, n, p0, upper=alternative == "greater"))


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


def wilson(k: int, n: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n: the p whose score test ``|k/n - p| <= z sqrt(p(1-p)/n)``
    does not reject (Wilson 1927, JASA 22:209; recommended over the Wald interval by Brown, Cai & DasGupta 2001,
    Stat. Sci. 16:101). ``z`` is the standard normal ``(1 + level) / 2`` quantile; 0/n gives a lower end of 0 and
    n/n an upper end of 1, exactly."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"k={k}, n={n}: need 0 <= k <= n and n >= 1")
    z = NormalDist().inv_cdf((1 + level) / 2)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (0.0 if k == 0 else centre - half), (1.0 if k == n else centre + half)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p of Fisher's exact test (Fisher 1935; Agresti 2002, Categorical Data Analysis, sec. 3.5.1) that
    the completion rates k1/n1 and k2/n2 are equal: given the margins, the first group's count is hypergeometric,
    and p sums the probabilities of every table no more likely than the observed one, with R's ``fisher.test``
    relative tolerance ``1 + 1e-7`` on "no more likely". Exact: integer binomial coefficients (``math.comb``)."""
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2) or n1 + n2 == 0:
        raise ValueError(f"{k1}/{n1} vs {k2}/{n2}: need 0 <= k <= n")
    total = k1 + k2
    weight = {x: math.comb(n1, x) * math.comb(n2, total - x) for x in range(max(0, total - n2), min(n1, total) + 1)}
    obs = weight[k1]
    tail = sum(w for w in weight.values() if w * 10**7 <= obs * (10**7 + 1))  # w <= obs * (1 + 1e-7), in integers
    return min(1.0, tail / math.comb(n1 + n2, total))


def fisher_greater(k1: int, n1: int, k2: int, n2: int) -> float:
    """One-sided p of Fisher's exact test that the second rate exceeds the first: given the margins, the chance of
    a second-group count of ``k2`` or more (the upper hypergeometric tail). Exact, in integers."""
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2) or n1 + n2 == 0:
        raise ValueError(f"{k1}/{n1} vs {k2}/{n2}: need 0 <= k <= n")
    total = k1 + k2
    upper = sum(math.comb(n2, x) * math.comb(n1, total - x) for x in range(k2, min(n2, total) + 1))
    return upper / math.comb(n1 + n2, total)


def fisher_power(p1: float, p2: float, n: int, alpha: float) -> float:
    """The power of :func:`fisher_greater` at level ``alpha`` with ``n`` runs an arm, if the true rates are ``p1``
    and ``p2``: the probability, summed exactly over every pair of counts, that the test rejects. A planning
    figure for a study's seeds (no normal approximation: at 20-40 seeds an arm the exact test is what is used)."""
    binom = [[math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)] for p in (p1, p2)]
    return float(
        sum(
            binom[0][k1] * binom[1][k2]
            for k1 in range(n + 1)
            for k2 in range(n + 1)
            if fisher_greater(k1, n, k2, n) <= alpha
        )
    )


def newcombe_difference(k1: int, n1: int, k2: int, n2: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """The interval of the difference of rates k1/n1 - k2/n2 from the two Wilson intervals (Newcombe 1998,
    Stat. Med. 17:873, method 10, the "hybrid score" interval): with (l_i, u_i) the Wilson interval of rate p_i at
    ``level``, ``(d - sqrt((p1 - l1)^2 + (u2 - p2)^2), d + sqrt((u1 - p1)^2 + (p2 - l2)^2))``, d = p1 - p2. Unlike
    the Wald interval it stays inside [-1, 1] and keeps a width at 0/n and n/n."""
    l1, u1 = wilson(k1, n1, level)
    l2, u2 = wilson(k2, n2, level)
    p1, p2 = k1 / n1, k2 / n2
    d = p1 - p2
    return d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


class Equivalence(NamedTuple):
    """Two one-sided tests (TOST, Schuirmann 1987, J. Pharmacokin. Biopharm. 15:657) of an effect theta against
    the margins ``(low, high)``: H0_low theta <= low and H0_high theta >= high, each at ``alpha``. Rejecting
    both (``equivalent``) is the same as the ``1 - 2 alpha`` interval lying inside the margins; each one alone is
    a non-inferiority claim on its side."""

    estimate: float
    interval: tuple[float, float]
    """The ``1 - 2 alpha`` two-sided interval: its ends are the two one-sided ``1 - alpha`` bounds."""
    margin: tuple[float, float]
    p_low: float
    """p of H0_low (theta <= margin[0])."""
    p_high: float
    """p of H0_high (theta >= margin[1])."""
    alpha: float

    @property
    def above_low(self) -> bool:
        """theta > margin[0] is shown at ``alpha``."""
        return self.p_low < self.alpha

    @property
    def below_high(self) -> bool:
        """theta < margin[1] is shown at ``alpha``."""
        return self.p_high < self.alpha

    @property
    def equivalent(self) -> bool:
        return self.above_low and self.below_high

    @property
    def p(self) -> float:
        """The TOST p: the larger of the two."""
        return max(self.p_low, self.p_high)


def _lower_bound(k1: int, n1: int, k2: int, n2: int, a: float) -> float:
    """The one-sided lower confidence bound of k1/n1 - k2/n2 at confidence 1 - a, for a in (0, 1): the lower end
    of Newcombe's two-sided 1 - 2a interval for a <= 1/2, the upper end of the 2a - 1 one above (one increasing
    family of bounds, the point estimate at a = 1/2)."""
    if a <= 0.5:
        return newcombe_difference(k1, n1, k2, n2, 1.0 - 2.0 * a)[0]
    return newcombe_difference(k1, n1, k2, n2, 2.0 * a - 1.0)[1]


def _inverted_p(k1: int, n1: int, k2: int, n2: int, margin: float) -> float:
    """p of H0: p1 - p2 <= margin, by inverting the bounds: the smallest a whose 1 - a lower bound exceeds
    ``margin`` (bisection to 2^-50; 0.0 and 1.0 at the ends)."""
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = (lo + hi) / 2
        if _lower_bound(k1, n1, k2, n2, mid) > margin:
            hi = mid
        else:
            lo = mid
    return hi


def tost_proportions(k1: int, n1: int, k2: int, n2: int, margin: float, alpha: float = 0.05) -> Equivalence:
    """TOST that the rates differ by less than ``margin``, on d = k1/n1 - k2/n2 with Newcombe's hybrid score
    bounds (:func:`newcombe_difference`): the interval is the ``1 - 2 alpha`` one, and each p is the smallest
    level at which that side's one-sided bound clears its margin (the test that inverts the interval)."""
    if n1 < 1 or n2 < 1 or not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"{k1}/{n1} vs {k2}/{n2}: need 0 <= k <= n and n >= 1")
    if not 0 < margin <= 1 or not 0 < alpha < 0.5:
        raise ValueError(f"margin={margin}, alpha={alpha}: need 0 < margin <= 1 and 0 < alpha < 0.5")
    return Equivalence(
        estimate=k1 / n1 - k2 / n2,
        interval=newcombe_difference(k1, n1, k2, n2, 1.0 - 2.0 * alpha),
        margin=(-margin, margin),
        p_low=_inverted_p(k1, n1, k2, n2, -margin),
        p_high=_inverted_p(k2, n2, k1, n1, -margin),  # d >= m is -d <= -m: the arms swapped
        alpha=alpha,
    )


def holm(ps: list[float]) -> list[float]:
    """Holm's step-down adjustment of p-values for testing them together (Holm 1979): each p times the number of
    hypotheses not yet rejected, made monotone, capped at 1."""
    order = sorted(range(len(ps)), key=lambda i: ps[i])
    adjusted, running = [1.0] * len(ps), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(ps) - rank) * ps[i]))
        adjusted[i] = running
    return adjusted


def sign_test(a: ArrayLike, b: ArrayLike) -> tuple[int, int, float]:
    """The exact two-sided sign test of paired values (Dixon & Mood 1946, JASA 41:557; Conover 1999, Practical
    Nonparametric Statistics, sec. 3.4): ``(n_below, n_above, p)`` with n_below the pairs where ``a < b`` and n_above
    where ``a > b``; ties are dropped, and ``p = min(1, 2 P(B <= min(n_below, n_above)))`` for B ~ Binomial(n, 1/2),
    n the untied pairs, in integers (``math.comb``). Only signs enter, so times right-censored at a budget shared by
    the pair are compared exactly (a run censored at the budget is slower than one that finished within it; two
    censored runs tie)."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    below, above = int((d > 0).sum()), int((d < 0).sum())
    n = below + above
    tail = sum(math.comb(n, i) for i in range(min(below, above) + 1))
    return below, above, min(1.0, 2 * tail / 2**n)


def wilcoxon_signed_rank(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """The exact two-sided Wilcoxon signed-rank test of paired values (Wilcoxon 1945, Biometrics Bull. 1:80;
    Hollander, Wolfe & Chicken 2014, Nonparametric Statistical Methods, sec. 3.1): ``(w_plus, p)``, w_plus the sum
    of the ranks of ``|a - b|`` over the pairs with ``a > b``. Zero differences are dropped first (Wilcoxon's
    convention, scipy's default ``zero_method="wilcox"``), tied ``|a - b|`` get their average rank, and p is
    ``min(1, 2 min(P(W <= w_plus), P(W >= w_plus)))`` under the permutation distribution of W given these ranks
    (every sign pattern equally likely), counted exactly in integers; without ties that is the classical exact null
    (R's ``wilcox.test(exact = TRUE)``). Unlike :func:`sign_test` it needs the sizes of the differences, so it is
    not valid for a pair with one censored run (its difference is only a bound)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[d != 0]
    if d.size == 0:
        return 0.0, 1.0
    counts, obs = _signed_rank_null(d)
    low, high = int(counts[: obs + 1].sum()), int(counts[obs:].sum())
    return obs / 2, min(1.0, 2 * min(low, high) / 2**d.size)


def wilcoxon_greater(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """The exact one-sided Wilcoxon signed-rank tests of :func:`wilcoxon_signed_rank`'s null: ``(p_greater,
    p_less)``, P(W+ >= w+) (the differences ``a - b`` lean positive) and P(W+ <= w+). Each is the tail in its
    direction, so the direction comes from the ranks, not from the median difference (which can disagree)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[d != 0]
    if d.size == 0:
        return 1.0, 1.0
    counts, obs = _signed_rank_null(d)
    return int(counts[obs:].sum()) / 2**d.size, int(counts[: obs + 1].sum()) / 2**d.size


def _signed_rank_null(d: np.ndarray) -> tuple[np.ndarray, int]:
    """The permutation distribution of twice W+ for the non-zero differences ``d`` (counts over the 2^n sign
    patterns, average ranks for ties, all in integers) and twice the observed W+."""
    absd = np.abs(d)
    order = np.argsort(absd, kind="stable")
    ranks2 = np.empty(d.size, dtype=np.int64)  # twice the average ranks: integers
    srt = absd[order]
    start = 0
    for end in range(1, d.size + 1):
        if end == d.size or srt[end] != srt[start]:
            ranks2[order[start:end]] = start + end + 1  # 2 * mean of ranks start+1 .. end
            start = end
    counts = np.zeros(int(ranks2.sum()) + 1, dtype=object)
    counts[0] = 1
    for r in ranks2:  # each rank joins W+ or not, every sign pattern once
        counts[r:] = counts[r:] + counts[: counts.size - r].copy()
    return counts, int(ranks2[d > 0].sum())


def trim_mean(values: ArrayLike, proportion: float = 0.25) -> float:
    """The mean after cutting ``int(proportion * n)`` values from each end of the sorted values: exactly scipy's
    ``scipy.stats.trim_mean(x, proportion)`` (which rounds the cut down, so n = 10 keeps 6 values and n < 4 keeps
    all)."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    cut = int(proportion * x.size)
    if x.size == 0 or cut >= x.size - cut:
        raise ValueError(f"nothing left after cutting {cut} of {x.size} values from each end")
    return float(x[cut : x.size - cut].mean())


def iqm(values: ArrayLike) -> float:
    """The interquartile mean of Agarwal et al. 2021 ("Deep RL at the Edge of the Statistical Precipice", NeurIPS;
    rliable's ``metrics.aggregate_iqm`` is ``scipy.stats.trim_mean(x, 0.25)``): :func:`trim_mean` at 25%."""
    return trim_mean(values, 0.25)


def stratified_bootstrap_ci(
    arms: Sequence[ArrayLike],
    statistic: Callable[..., float],
    *,
    level: float = CI_LEVEL,
    resamples: int = RESAMPLES,
    seed: int = 0,
) -> tuple[float, tuple[float, float] | None]:
    """``statistic(*arms)`` and its percentile-bootstrap interval, resampling each arm's rows (axis 0) with
    replacement within that arm: the stratified bootstrap of Agarwal et al. 2021 (sec. 4; rliable's
    ``StratifiedBootstrap``) with one stratum per arm, the percentile interval of Efron & Tibshirani 1993 (ch. 13).
    Stack per-run columns (time, observed flag, ...) into a 2-D arm to resample them together. The interval is
    ``None`` when an arm has fewer than 2 rows; non-finite resampled statistics are left out (:func:`percentile_ci`).
    """
    xs = [np.asarray(arm) for arm in arms]
    point = float(statistic(*xs))
    if any(len(x) < 2 for x in xs):
        return point, None
    rng = np.random.default_rng(seed)
    idx = [rng.integers(0, len(x), size=(resamples, len(x))) for x in xs]
    stats = np.array([statistic(*(x[i[r]] for x, i in zip(xs, idx, strict=True))) for r in range(resamples)])
    return point, percentile_ci(stats.astype(np.float64), level)


def paired_median_ratio(
    a: ArrayLike, b: ArrayLike, *, level: float = CI_LEVEL, resamples: int = RESAMPLES, seed: int = 0
) -> tuple[float, tuple[float, float] | None]:
    """``median(b) / median(a)`` for arms whose i-th values share seed i, and its paired percentile-bootstrap
    interval: each resample draws seed indices once, with replacement, and takes both arms at those indices (the
    bootstrap of pairs, Efron & Tibshirani 1993, sec. 9.5), so the variation the arms share through their common
    trajectory cancels in the ratio. Medians are ``np.median``'s; a time censored at the budget enters as the
    budget, which leaves a median exact only while fewer than half the values are censored."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired arms need one value per seed each, got shapes {x.shape} and {y.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        point = float(np.median(y) / np.median(x))
        if x.size < 2:
            return point, None
        idx = np.random.default_rng(seed).integers(0, x.size, size=(resamples, x.size))
        return point, percentile_ci(np.median(y[idx], axis=1) / np.median(x[idx], axis=1), level)


def small_sample_warning(*arms: ArrayLike, min_n: int = 5) -> str | None:
    """Why an interval over these arms means little, or ``None``: an arm with fewer than ``min_n`` values (a
    bootstrap of 2-4 runs resamples a handful of distinct sets), or an arm whose values are all identical (it adds
    no spread to any resample, so the interval is too narrow, and a point when every arm is constant)."""
    problems = []
    for i, arm in enumerate(arms):
        x = np.asarray(arm, dtype=np.float64)
        if x.size < min_n:
            problems.append(f"arm {i} has n = {x.size} < {min_n}")
        elif np.all(x == x[0]):
            problems.append(f"arm {i} is constant ({x[0]:g} x {x.size})")
    return "; ".join(problems) + ": the interval means little" if problems else None


POWER = 0.8


def _z_sum(level: float, power: float) -> float:
    return NormalDist().inv_cdf(1 - (1 - level) / 2) + NormalDist().inv_cdf(power)


def seeds_for_power(
    a: ArrayLike,
    b: ArrayLike,
    *,
    paired: bool,
    ratio: float | None = None,
    level: float = CI_LEVEL,
    power: float = POWER,
) -> int | None:
    """Seeds per arm (pairs, when ``paired``) that a test of the mean log ratio b / a needs to find an effect with
    probability ``power`` at ``level``, from the measured spread (the normal approximation of a power analysis,
    Cohen 1988): paired, n = ((z_a + z_b) s_d / |delta|)^2 with d_i = log(b_i / a_i); unpaired,
    n = 2 ((z_a + z_b) s / |delta|)^2 with s the pooled standard deviation of the logs. The effect delta is
    log(``ratio``), the smallest effect of interest, when given (planning for the measured effect instead chases
    noise); else the measured one. ``None`` when an arm has fewer than 2 values or a value <= 0, or when there is
    no effect to find."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if min(x.size, y.size) < 2 or np.any(x <= 0) or np.any(y <= 0) or (paired and x.shape != y.shape):
        return None
    if paired:
        d = np.log(y) - np.log(x)
        effect, spread, arms = float(d.mean()), float(d.std(ddof=1)), 1
    else:
        lx, ly = np.log(x), np.log(y)
        effect = float(ly.mean() - lx.mean())
        spread = math.sqrt(((lx.size - 1) * lx.var(ddof=1) + (ly.size - 1) * ly.var(ddof=1)) / (lx.size + ly.size - 2))
        arms = 2
    if ratio is not None:
        effect = math.log(ratio)
    if effect == 0:
        return None
    return max(2, math.ceil(arms * (_z_sum(level, power) * spread / abs(effect)) ** 2))


def seeds_for_noninferiority(
    k1: int, n1: int, k2: int, n2: int, margin: float, *, alpha: float = 0.05, power: float = POWER
) -> int | None:
    """Seeds per arm for a one-sided test at ``alpha`` to show p1 - p2 > -margin with probability ``power`` if the
    true rates were the measured ones (the normal approximation, Chow, Shao & Wang 2008, Sample Size Calculations
    in Clinical Research, sec. 4.2: n = (z_{1-alpha} + z_{power})^2 (p1 q1 + p2 q2) / (p1 - p2 + margin)^2);
    ``None`` when the measured difference is at or past the margin (no number of seeds shows it then)."""
    if not n1 or not n2:
        return None
    p1, p2 = k1 / n1, k2 / n2
    gap = p1 - p2 + margin
    if gap <= 0:
        return None
    z = NormalDist().inv_cdf(1 - alpha) + NormalDist().inv_cdf(power)
    return max(2, math.ceil(z * z * (p1 * (1 - p1) + p2 * (1 - p2)) / gap**2))
