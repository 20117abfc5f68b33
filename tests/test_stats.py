"""Statistics for censored RL results (dqn_patrol/analysis/stats.py, censored.py, losscurve.py) on cases worked
out by hand or by an independent formula."""

from __future__ import annotations

import itertools
import math
from statistics import NormalDist

import numpy as np
import pytest

from dqn_patrol.analysis.censored import (
    censored_iqm,
    kaplan_meier,
    km_median,
    km_median_ratio_tost,
    km_quantile,
    probability_of_improvement,
    probability_of_improvement_ci,
)
from dqn_patrol.analysis.extensions import Run, censored_quantile
from dqn_patrol.analysis.losscurve import loss_auc, t90
from dqn_patrol.analysis.stats import (
    bootstrap_mean,
    bootstrap_ratio,
    fisher_exact,
    iqm,
    newcombe_difference,
    paired_median_ratio,
    seeds_for_noninferiority,
    sign_test,
    small_sample_warning,
    stratified_bootstrap_ci,
    tost_proportions,
    trim_mean,
    wilcoxon_signed_rank,
    wilson,
)

# --- Kaplan-Meier ---------------------------------------------------------------------------------------------


def test_kaplan_meier_with_censoring_by_hand():
    # t=2: 5 at risk, 1 event -> S = 4/5 = 0.8
    # t=3: 4 at risk (the run censored at 3 is still at risk at 3), 1 event -> S = 0.8 * 3/4 = 0.6
    # t=5: 2 at risk (5 and 8), 1 event -> S = 0.6 * 1/2 = 0.3; the censoring at 8 adds no step
    t, s = kaplan_meier([2, 3, 3, 5, 8], [1, 1, 0, 1, 0])
    assert t.tolist() == [2.0, 3.0, 5.0]
    assert s == pytest.approx([0.8, 0.6, 0.3])
    assert km_median([2, 3, 3, 5, 8], [1, 1, 0, 1, 0]) == 5.0  # S(3) = 0.6 > 0.5, S(5) = 0.3 <= 0.5
    assert km_quantile([2, 3, 3, 5, 8], [1, 1, 0, 1, 0], 0.25) == 3.0  # first S <= 0.75


def test_kaplan_meier_without_censoring_is_the_empirical_survival_function():
    times = np.array([4.0, 1.0, 3.0, 3.0, 2.0, 7.0, 3.0])
    t, s = kaplan_meier(times, np.ones(times.size, dtype=bool))
    assert t.tolist() == sorted(set(times.tolist()))
    assert s == pytest.approx([(times > u).mean() for u in t])
    for q in (0.1, 0.25, 0.5, 0.75, 0.9):
        assert km_quantile(times, np.ones(times.size, dtype=bool), q) == np.quantile(times, q, method="inverted_cdf")


def test_km_median_none_while_half_the_runs_are_censored():
    assert km_median([1, 5, 5, 5], [1, 0, 0, 0]) is None  # S = 3/4 after 1, then only censorings
    assert km_median([1, 2, 5, 5], [1, 1, 0, 0]) == 2.0  # S = 0.5 after 2: "<= 0.5" takes the step's start


def test_km_quantiles_match_the_extensions_table_at_one_budget():
    steps = [100, 200, None, None, 150, None]
    runs = [Run("a", 0, s is not None, s, s if s is not None else 1000, 0.0, 0.0) for s in steps]
    times = [s if s is not None else 1000 for s in steps]
    observed = [s is not None for s in steps]
    for q in (0.25, 0.5, 0.75):
        assert km_quantile(times, observed, q) == censored_quantile(runs, q)


# --- IQM ------------------------------------------------------------------------------------------------------


def test_iqm_trims_int_n_over_4_from_each_end():
    # n = 8: sorted -50 1 | 3 4 6 7 | 10 100, cut 2 each side -> (3+4+6+7)/4 = 5
    assert iqm([10, 1, 7, 3, 100, 4, 6, -50]) == 5.0
    # n = 10: int(2.5) = 2 each side, 6 kept: sorted -1000 1 | 2 3 4 5 6 7 | 8 1000 -> 27/6 = 4.5
    assert iqm([5, 3, 1000, 8, 2, -1000, 7, 4, 6, 1]) == 4.5
    x = np.random.default_rng(0).normal(size=37)  # cut 9: the direct computation
    assert iqm(x) == pytest.approx(np.sort(x)[9:28].mean())
    assert trim_mean(x, 0.1) == pytest.approx(np.sort(x)[3:34].mean())


@pytest.mark.parametrize("values", [[3.0], [1.0, 5.0], [2.0, 9.0, 4.0]])
def test_iqm_of_fewer_than_4_is_the_mean(values):
    assert iqm(values) == pytest.approx(np.mean(values))


def test_censored_iqm_says_when_censoring_reaches_the_middle():
    # one budget (100), n = 8, cut 2: the 2 censored runs are the top two, trimmed -> (30+40+50+60)/4 = 45, exact
    r = censored_iqm([10, 20, 30, 40, 50, 60, 100, 100], [1, 1, 1, 1, 1, 1, 0, 0])
    assert (r.value, r.n_censored_inside, r.lower_bound) == (45.0, 0, False)
    # 3 censored: one is kept in the middle -> (30+40+50+100)/4 = 55, a lower bound
    r = censored_iqm([10, 20, 30, 40, 50, 100, 100, 100], [1, 1, 1, 1, 1, 0, 0, 0])
    assert (r.value, r.n_censored_inside, r.lower_bound) == (55.0, 1, True)
    # a censoring tied with an observed time sorts above it: the two censored 60s are trimmed, the observed 60 kept
    r = censored_iqm([10, 20, 30, 40, 50, 60, 60, 60], [1, 1, 1, 1, 1, 0, 1, 0])
    assert (r.value, r.n_censored_inside) == (45.0, 0)


def test_censored_iqm_bounds_every_completion_of_the_censored_runs():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 13))
        times = rng.integers(1, 20, size=n).astype(float)
        observed = rng.random(n) < 0.6
        r = censored_iqm(times, observed)
        truth = times + np.where(observed, 0.0, rng.integers(0, 30, size=n))  # any true times past the censoring
        if r.lower_bound:
            assert iqm(truth) >= r.value - 1e-12
        else:
            assert iqm(truth) == pytest.approx(r.value)


# --- probability of improvement -------------------------------------------------------------------------------


def test_probability_of_improvement_by_hand():
    # pairs (1,2)=1 (1,4)=1 (2,2)=1/2 (2,4)=1 (3,2)=0 (3,4)=1 -> 4.5/6
    assert probability_of_improvement([1, 2, 3], [2, 4]) == pytest.approx(4.5 / 6)
    assert probability_of_improvement([2, 4], [1, 2, 3]) == pytest.approx(1.5 / 6)  # P(X<Y) + P(Y<X) = 1
    # one budget (100): the censored x loses to neither censored y (ties, 1/2 each), the completed x beats both
    assert probability_of_improvement([5, 100], [100, 100]) == pytest.approx((1 + 1 + 0.5 + 0.5) / 4)


def test_probability_of_improvement_is_u_over_nm_and_half_for_identical_arms():
    rng = np.random.default_rng(2)
    x, y = rng.integers(0, 6, size=9), rng.integers(0, 6, size=7)
    brute = sum((a < b) + 0.5 * (a == b) for a in x for b in y) / (x.size * y.size)
    assert probability_of_improvement(x, y) == pytest.approx(brute)
    assert probability_of_improvement(x, x) == 0.5
    point, ci = probability_of_improvement_ci(x, x, resamples=500)
    assert point == 0.5 and ci is not None and ci[0] < 0.5 < ci[1]
    assert probability_of_improvement_ci([3, 3, 3], [3, 3], resamples=200) == (0.5, (0.5, 0.5))


# --- bootstraps -----------------------------------------------------------------------------------------------


def test_stratified_bootstrap_reproduces_the_independent_ones():
    # same generator, same draws in the same order: the stratified bootstrap of one / two arms is bootstrap_mean /
    # bootstrap_ratio
    rng = np.random.default_rng(3)
    a, b = rng.exponential(2.0, size=12), rng.exponential(3.0, size=9)
    p1, ci1 = stratified_bootstrap_ci([a], np.mean, resamples=1000, seed=4)
    p2, ci2 = bootstrap_mean(a.tolist(), resamples=1000, seed=4)
    assert p1 == pytest.approx(p2) and ci1 == pytest.approx(ci2)
    p1, ci1 = stratified_bootstrap_ci([a, b], lambda u, v: u.mean() / v.mean(), resamples=1000, seed=4)
    p2, ci2 = bootstrap_ratio(a.tolist(), b.tolist(), resamples=1000, seed=4)
    assert p1 == pytest.approx(p2) and ci1 == pytest.approx(ci2)
    assert stratified_bootstrap_ci([a[:1], b], lambda u, v: 0.0)[1] is None


def test_stratified_bootstrap_resamples_rows_of_a_2d_arm_together():
    arm = np.column_stack([[5.0, 6.0, 7.0, 8.0], [1, 1, 0, 0]])  # (time, observed): a row stays whole
    seen: list[np.ndarray] = []

    def record(m: np.ndarray) -> float:
        seen.append(m.copy())
        return 0.0

    stratified_bootstrap_ci([arm], record, resamples=50)
    assert all(set(map(tuple, m.tolist())) <= set(map(tuple, arm.tolist())) for m in seen)


def test_paired_ratio_of_medians_cancels_what_the_arms_share():
    a = np.random.default_rng(5).lognormal(8.0, 0.6, size=20)
    b = 2 * a  # each seed's B run takes twice its A run
    point, ci = paired_median_ratio(a, b, resamples=2000, seed=6)
    assert point == pytest.approx(2.0) and ci == pytest.approx((2.0, 2.0))
    upoint, uci = stratified_bootstrap_ci([a, b], lambda u, v: np.median(v) / np.median(u), resamples=2000, seed=6)
    assert upoint == pytest.approx(2.0) and uci is not None and uci[0] < 1.9 and uci[1] > 2.1
    c = a * np.random.default_rng(7).lognormal(0.0, 0.3, size=20)
    assert paired_median_ratio(a, c, resamples=500, seed=8) == paired_median_ratio(a, c, resamples=500, seed=8)
    assert paired_median_ratio(a, c, resamples=500, seed=8) != paired_median_ratio(a, c, resamples=500, seed=9)


# --- exact tests ----------------------------------------------------------------------------------------------


def test_sign_test_9_of_10():
    a = np.arange(10.0)
    b = a + np.array([1, 1, 1, 1, 1, 1, 1, 1, 1, -1])  # 9 pairs a < b, 1 pair a > b
    assert sign_test(a, b) == (9, 1, pytest.approx(2 * (1 + 10) / 1024))  # 2 P(B <= 1), B ~ Bin(10, 1/2)
    assert sign_test(np.append(a, [3, 3]), np.append(b, [3, 3]))[2] == pytest.approx(0.021484375)  # ties dropped
    assert sign_test([1, 2], [1, 2]) == (0, 0, 1.0)
    assert sign_test([1, 2, 3, 4, 5], [2, 3, 4, 5, 6])[2] == pytest.approx(2 / 32)


def _wilcoxon_brute(d: list[float]) -> tuple[float, float]:
    d = [x for x in d if x != 0]
    mags = [abs(x) for x in d]
    ranks = [sum(m < v for m in mags) + (sum(m == v for m in mags) + 1) / 2 for v in mags]  # average ranks
    obs = sum(r for r, x in zip(ranks, d, strict=True) if x > 0)
    ws = [sum(r for r, s in zip(ranks, signs, strict=True) if s) for signs in itertools.product([0, 1], repeat=len(d))]
    low, high = np.mean([w <= obs for w in ws]), np.mean([w >= obs for w in ws])
    return float(obs), min(1.0, 2 * float(min(low, high)))


def test_wilcoxon_signed_rank_exact():
    # n = 5, W+ = 1+2+3+4 = 10: 10 of the 32 sign patterns have W+ >= 10 -> p = 2 * 10/32
    assert wilcoxon_signed_rank([1, 2, 3, 4, -5], [0] * 5) == (10.0, pytest.approx(0.625))
    assert wilcoxon_signed_rank([1, 2, 3, 4, 5], [0] * 5) == (15.0, pytest.approx(2 / 32))
    d = [1, 1, 2, -3, 3, 4, -0.5, 0, 2.5, -1]  # ties among |d| and a zero
    w, p = wilcoxon_signed_rank(d, [0] * len(d))
    assert (w, p) == pytest.approx(_wilcoxon_brute(d))
    assert wilcoxon_signed_rank([1, 2], [1, 2]) == (0.0, 1.0)


def test_wilcoxon_one_sided_tails_follow_the_ranks_not_the_median():
    from dqn_patrol.analysis.stats import wilcoxon_greater

    # n = 5, W+ = 10: P(W+ >= 10) = 10/32; P(W+ <= 10) = 1 - P(W+ >= 11) = 1 - 7/32 (the complements of sum <= 4)
    greater, less = wilcoxon_greater([1, 2, 3, 4, -5], [0] * 5)
    assert greater == pytest.approx(10 / 32) and less == pytest.approx(1 - 7 / 32)
    # a positive median with the larger ranks negative: the ranks lean negative, so "greater" does not reject
    d = np.r_[np.full(6, 0.01), np.full(4, -1.0)]
    assert np.median(d) > 0
    greater, less = wilcoxon_greater(d, np.zeros(10))
    assert less < greater and greater > 0.5
    _, p2 = wilcoxon_signed_rank(d, np.zeros(10))
    assert less == pytest.approx(p2 / 2)  # the two-sided p halved, on the side the ranks lean


def test_fisher_exact():
    # tea tasting, 3/4 vs 1/4: tables x = 0..4 have weights C(4,x) C(4,4-x) = 1 16 36 16 1 of C(8,4) = 70;
    # observed x = 3 (16): p = (1 + 16 + 16 + 1) / 70
    assert fisher_exact(3, 4, 1, 4) == pytest.approx(34 / 70)
    assert fisher_exact(3, 4, 1, 4) == pytest.approx(0.4857, abs=1e-4)
    # 9/10 vs 0/10: weights C(10,x) C(10,9-x); only x = 9 and x = 0 weigh as little as the observed (10 each)
    assert fisher_exact(9, 10, 0, 10) == pytest.approx(2 * math.comb(10, 9) * math.comb(10, 0) / math.comb(20, 9))
    assert fisher_exact(9, 10, 0, 10) == pytest.approx(1.1908e-4, rel=1e-4)
    assert fisher_exact(0, 10, 9, 10) == fisher_exact(9, 10, 0, 10)
    assert fisher_exact(5, 10, 5, 10) == 1.0 and fisher_exact(0, 5, 0, 7) == 1.0 and fisher_exact(4, 8, 2, 4) == 1.0


def test_wilson_interval():
    lo, hi = wilson(9, 10)
    assert lo == pytest.approx(0.5958, abs=1e-4) and hi == pytest.approx(0.9821, abs=1e-4)
    z2 = 1.959963984540054**2
    assert wilson(0, 10) == (0.0, pytest.approx(z2 / (10 + z2)))  # k = 0: the upper end is z^2 / (n + z^2)
    assert wilson(10, 10) == (pytest.approx(10 / (10 + z2)), 1.0)


def test_small_sample_warning():
    assert small_sample_warning([1.0, 2.0]) is not None
    assert small_sample_warning([3.0] * 20) is not None  # constant: the bootstrap interval is a point
    varied = np.random.default_rng(10).normal(size=20)
    assert small_sample_warning(varied) is None
    assert small_sample_warning(varied, varied[:3]) is not None


# --- loss curves ----------------------------------------------------------------------------------------------

TAU = 500.0
STEPS = np.arange(1, 20_001)
DECAY = 1 + 9 * np.exp(-STEPS / TAU)
# The smoothed point j (mean of steps j+1 .. j+200, belonging to step j + 101) is 1 + 9 c exp(-(j+1)/TAU) with c
# the window's mean of exp(-k/TAU), so its excess over the final level 1 falls to 10% of s_0's at j = TAU ln 10.
T90_DECAY = 101 + math.ceil(TAU * math.log(10))  # 1253


def test_t90_of_an_exponential_decay():
    assert t90(DECAY) == T90_DECAY
    noisy = DECAY + np.random.default_rng(11).normal(0.0, 0.5, size=DECAY.size)
    assert t90(noisy) == pytest.approx(T90_DECAY, rel=0.05)


def test_t90_ignores_a_dip_shorter_than_the_hold():
    dipped = DECAY.copy()
    dipped[849:949] = 0.0  # 100 steps at 0 pull the smoothed curve under the threshold for fewer than 200 points
    assert t90(dipped) == T90_DECAY
    early = t90(dipped, hold=1)  # a detector without the hold stops at the dip
    assert early is not None and early < 1000


def test_t90_starts_from_the_peak_of_a_warm_up():
    warm = np.concatenate([np.zeros(300), DECAY])  # loss 0 while the buffer fills: below any threshold
    assert t90(warm) == 300 + T90_DECAY


def test_t90_censored():
    assert t90(np.ones(5000)) is None  # flat
    assert t90(1 + np.random.default_rng(12).normal(0.0, 0.5, size=5000)) is None  # flat and noisy
    assert t90(DECAY[:599]) is None  # shorter than 3 windows
    assert t90(DECAY, horizon=30_000) is None  # shorter than the horizon
    assert t90(DECAY, horizon=10_000) == T90_DECAY
    rising = 10 - 9 * np.exp(-STEPS / TAU)
    assert t90(rising) is None


def test_loss_auc():
    assert loss_auc(np.array([1.0, 2, 3, 4, 5, 6]), 4) == 2.5
    assert loss_auc(np.array([1.0, 2, 3]), 4) is None
    h = 1000  # sum_{t=1}^{H} exp(-t/TAU) as a geometric series
    geometric = math.exp(-1 / TAU) * (1 - math.exp(-h / TAU)) / (1 - math.exp(-1 / TAU))
    assert loss_auc(DECAY, h) == pytest.approx(1 + 9 * geometric / h)


def test_seeds_for_power_from_the_measured_spread_by_hand():
    from dqn_patrol.analysis.stats import seeds_for_power

    z = 1.959964 + 0.841621  # two-sided 95% and 80% power
    # paired: log ratios 0.5, 0.5, 1.5, 1.5: mean 1, sd sqrt(1/3); n = z^2 / 3 = 2.62 -> 3 pairs
    x, y = np.ones(4), np.exp([0.5, 0.5, 1.5, 1.5])
    assert z**2 / 3 == pytest.approx(2.616, abs=1e-3)
    assert seeds_for_power(x, y, paired=True) == 3
    # unpaired: logs 0, 0, 1, 1 against 1, 1, 2, 2: pooled sd sqrt(1/3), effect 1; n = 2 z^2 / 3 = 5.23 -> 6
    assert seeds_for_power(np.exp([0, 0, 1, 1]), np.exp([1, 1, 2, 2]), paired=False) == 6
    # a quarter of the effect with the same spread (log ratios -0.25, -0.25, 0.75, 0.75) needs 16x the seeds
    assert seeds_for_power(x, np.exp([-0.25, -0.25, 0.75, 0.75]), paired=True) == math.ceil(16 * z**2 / 3) == 42
    assert seeds_for_power(x, x, paired=True) is None  # no effect
    assert seeds_for_power([1.0], [2.0], paired=False) is None
    # planned for an effect of interest instead of the measured one: the same spread, log ratio log(0.5) for a
    # claimed halving: n = z^2 (1/3) / log(2)^2 = 5.45 -> 6 pairs, whatever the measured mean
    assert seeds_for_power(x, y, paired=True, ratio=0.5) == math.ceil(z**2 / 3 / math.log(2) ** 2) == 6
    assert seeds_for_power(x, x * np.exp([0, 0, 1, 1]), paired=True, ratio=0.5) == 6


# --- equivalence (TOST) ------------------------------------------------------------------------------------------


def test_newcombe_difference_matches_newcombe_1998_table_ii():
    # Newcombe 1998 (Stat. Med. 17:873), Table II, method 10, 95%: 56/70 - 48/80 and 9/10 - 3/10
    assert newcombe_difference(56, 70, 48, 80, 0.95) == pytest.approx((0.0524, 0.3339), abs=5e-5)
    assert newcombe_difference(9, 10, 3, 10, 0.95) == pytest.approx((0.1705, 0.8090), abs=5e-5)


def test_tost_proportions_by_hand_at_20_of_20_each():
    # Wilson's lower end for 20/20 is n / (n + z^2), so d's lower bound is -z^2 / (20 + z^2); at 90% (z = 1.6449)
    # that is -0.11916. The bound reaches the margin -0.25 where z^2 = 20/3: p = 1 - Phi(sqrt(20/3)) = 0.004912.
    t = tost_proportions(20, 20, 20, 20, 0.25)
    z2 = NormalDist().inv_cdf(0.95) ** 2
    assert t.interval == pytest.approx((-z2 / (20 + z2), z2 / (20 + z2)))
    assert t.p_low == pytest.approx(1 - NormalDist().cdf(math.sqrt(20 / 3)), rel=1e-9)
    assert t.p_high == pytest.approx(t.p_low)
    assert t.equivalent and t.p == t.p_low


def test_tost_proportions_p_is_the_level_where_the_bound_meets_the_margin():
    t = tost_proportions(17, 20, 20, 20, 0.25)
    assert t.interval[0] < -0.25 < t.interval[1]  # the 90% interval crosses the low margin: not shown
    assert not t.above_low and t.below_high and not t.equivalent
    # at the level 1 - 2 p_low the interval's lower end is the margin itself
    assert newcombe_difference(17, 20, 20, 20, 1 - 2 * t.p_low)[0] == pytest.approx(-0.25, abs=1e-9)
    assert t.p_low > 0.05


def test_tost_proportions_refuses_bad_counts():
    with pytest.raises(ValueError, match="need 0 <= k <= n"):
        tost_proportions(21, 20, 3, 20, 0.25)
    with pytest.raises(ValueError, match="margin"):
        tost_proportions(3, 20, 3, 20, 0.0)


def test_km_median_ratio_tost_equal_arms_and_a_slow_arm():
    rng = np.random.default_rng(3)
    times = rng.lognormal(10, 0.3, 40)
    done = np.ones(40, dtype=bool)
    same = km_median_ratio_tost((times[:20], done[:20]), (times[20:], done[20:]), (0.5, 2.0), resamples=2000)
    assert same.interval[0] <= same.estimate <= same.interval[1]
    assert same.equivalent  # a spread of 0.3 in log: well inside a factor of 2
    slow = km_median_ratio_tost((times[:20] * 4, done[:20]), (times[20:], done[20:]), (0.5, 2.0), resamples=2000)
    assert slow.above_low and not slow.below_high  # four times slower: the upper claim fails


def test_km_median_ratio_tost_counts_a_censored_median_against_the_claim():
    t = np.array([5.0, 6.0, 7.0, 100.0, 100.0, 100.0, 100.0])  # the median is held by the runs censored at 100
    e = np.array([True, True, True, False, False, False, False])
    res = km_median_ratio_tost((t, e), (t[:3], e[:3]), (0.5, 2.0), resamples=500)
    assert math.isinf(res.estimate) and not res.below_high and math.isinf(res.interval[1])
    both = km_median_ratio_tost((t, e), (t, e), (0.5, 2.0), resamples=500)
    assert math.isnan(both.estimate) and not both.above_low and not both.below_high


def test_seeds_for_noninferiority_by_hand():
    # p1 = p2 = 0.5, margin 0.25: (1.6449 + 0.8416)^2 (0.25 + 0.25) / 0.25^2 = 6.183 * 8 = 49.5 -> 50
    assert seeds_for_noninferiority(10, 20, 10, 20, 0.25) == 50
    assert seeds_for_noninferiority(5, 20, 12, 20, 0.25) is None  # -0.35: past the margin


def test_fisher_greater_and_its_exact_power():
    from math import comb

    from dqn_patrol.analysis.stats import fisher_exact, fisher_greater, fisher_power

    # 1/8 against 6/8: the tables with 6 or 7 of the 7 successes in the second group
    tail = (comb(8, 6) * comb(8, 1) + comb(8, 7) * comb(8, 0)) / comb(16, 7)
    assert fisher_greater(1, 8, 6, 8) == pytest.approx(tail)
    assert fisher_greater(3, 10, 3, 10) > 0.5 and fisher_greater(0, 10, 10, 10) < 1e-5
    assert fisher_greater(1, 8, 6, 8) <= fisher_exact(1, 8, 6, 8)  # one tail of the two-sided test
    # power by simulation agrees with the exact sum
    rng = np.random.default_rng(0)
    k1, k2 = rng.binomial(12, 0.2, 4000), rng.binomial(12, 0.7, 4000)
    simulated = np.mean([fisher_greater(a, 12, b, 12) <= 0.05 for a, b in zip(k1, k2, strict=True)])
    assert fisher_power(0.2, 0.7, 12, 0.05) == pytest.approx(simulated, abs=0.03)
    assert fisher_power(0.3, 0.3, 12, 0.05) <= 0.05  # the exact test keeps its level
