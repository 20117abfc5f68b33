"""The claims of section 4.3, each re-tested on the column its percentage came from, with its test and verdict.

The paper's "about 40% faster" and "about 30% faster" match its total-training-steps row (3100 / 5500 = 0.56 and
1800 / 2600 = 0.69), not its convergence-steps row; "faster" is tested on the task's own measure, learning steps
to the first greedy loop, right-censored at the run's end. Changeable mu and mu = 1e-6 share seed s's trajectory up
to the switch, so that claim is tested on pairs of seeds; the others compare independent groups.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from dqn_patrol.analysis.censored import gehan_test
from dqn_patrol.analysis.jobs import LOSS_HORIZON, Job, group_values
from dqn_patrol.analysis.stats import (
    binomial_p,
    bootstrap_ratio,
    clopper_pearson,
    fisher_exact,
    seeds_for_power,
    sign_test,
    small_sample_warning,
    stratified_bootstrap_ci,
)

MIN_SEEDS = 5  # an arm with fewer runs gets no verdict: a bootstrap of 2-4 runs resamples a handful of sets


LOWER, UPPER, NEITHER = "a lower bound", "an upper bound", "censored runs in both arms: neither bound"


def verdict(ci: tuple[float, float] | None, claimed: float | None, direction: str, bound: str = "") -> str:
    """Supported when the interval excludes 1 on the claimed side; not supported when it lies on the other side
    or excludes the claimed value while holding 1; inconclusive when it holds both (or is undefined).

    A ratio that censored runs make a bound keeps only what the bound allows: the true ratio of a lower bound can
    be anywhere above it, so its interval has no upper end (an upper bound's no lower end, and neither bound's
    none at all)."""
    if ci is None or not all(math.isfinite(v) for v in ci):
        return "inconclusive (too few runs)"
    lo = 0.0 if bound in (UPPER, NEITHER) else ci[0]
    hi = math.inf if bound in (LOWER, NEITHER) else ci[1]
    if (hi < 1.0) if direction == "<" else (lo > 1.0):
        return "supported"
    if (lo > 1.0) if direction == "<" else (hi < 1.0):
        return "not supported (opposite direction)"
    if claimed is not None and not lo <= claimed <= hi:
        return "not supported"
    return "inconclusive"


@dataclass
class Claim:
    label: str
    paper: str
    operationalisation: str
    ratio: float
    ci: tuple[float, float] | None
    n: str
    claimed: float | None
    direction: str
    test: str = "ratio of means, unpaired percentile bootstrap"
    warning: str | None = None
    needed: int | None = None  # seeds per arm (pairs) to find the claimed effect, 80% power (stats.seeds_for_power)
    arm_sizes: tuple[int, ...] = ()  # runs in each arm (pairs: one arm); below MIN_SEEDS, no verdict
    bound: str = ""  # LOWER, UPPER or NEITHER where censored runs make the ratio a bound (censoring_bound)
    caveat: str = ""  # what the verdict must be read with (a confound)
    direction_test: tuple[str, float] | None = None  # with NEITHER: a censoring-exact test's verdict and its p

    @property
    def verdict(self) -> str:
        if self.arm_sizes and min(self.arm_sizes) < MIN_SEEDS:
            return f"too few seeds for a verdict (n = {min(self.arm_sizes)} < {MIN_SEEDS})"
        said = verdict(self.ci, self.claimed, self.direction, self.bound)
        if self.bound == NEITHER and self.direction_test is not None and said.startswith("inconclusive"):
            said, p = self.direction_test  # the ratio bounds nothing: the direction from a test exact under censoring
            said += f" (by the test exact under censoring, p = {p:.2g})"
        return f"{said}; {self.caveat}" if self.caveat else said


def loss_auc(jobs: Sequence[Job], groups: Sequence[str]) -> dict[str, list[float]]:
    """Per group, each run's mean loss over learning steps 1..LOSS_HORIZON (runs that stopped before it have none)."""
    return {g: group_values(jobs, g, "loss_auc") for g in groups}


def censoring_bound(num_censored: int, den_censored: int) -> str:
    """What a ratio num / den of times with censored runs counted at their end is: a run censored in the numerator
    can only be slower (the ratio a lower bound); one in the denominator can only make it smaller (an upper bound)."""
    if num_censored and den_censored:
        return NEITHER
    if num_censored:
        return LOWER
    if den_censored:
        return UPPER
    return ""


def direction_by_test(p_faster: float, p_slower: float) -> tuple[str, float]:
    """A "<" claim's verdict from two one-sided p values of a test exact under censoring (num faster, num slower)."""
    if p_faster < 0.05:
        return "supported", p_faster
    if p_slower < 0.05:
        return "not supported (opposite direction)", p_slower
    return "inconclusive", min(1.0, 2 * min(p_faster, p_slower))


def _by_seed(jobs: Sequence[Job], group: str, key: str) -> dict[int, float]:
    return {
        j.seed: float(j.value(key))
        for j in jobs
        if j.finished and j.group == group and j.seed is not None and j.value(key) is not None
    }


def claims(jobs: Sequence[Job], resamples: int, seed: int) -> list[Claim]:
    """Section 4.3's claims, each on the measure and column it came from, with its test."""

    def v(group: str, key: str) -> list[float]:
        return group_values(jobs, group, key)

    def ratio_claim(
        label: str,
        paper: str,
        op: str,
        num: list[float],
        den: list[float],
        claimed: float | None,
        direction: str,
        caveat: str = "",
    ) -> Claim:
        r, ci = bootstrap_ratio(num, den, resamples=resamples, seed=seed)
        return Claim(
            label, paper, op, r, ci, f"{len(num)} / {len(den)}", claimed, direction, warning=few(num, den),
            needed=None if claimed is None else seeds_for_power(den, num, paired=False, ratio=claimed),
            arm_sizes=(len(num), len(den)),
            caveat=caveat,
        )  # fmt: skip

    def few(*arms: ArrayLike) -> str | None:
        return small_sample_warning(*arms) if min(np.size(a) for a in arms) < 5 else None

    def censored(group: str, seeds: Sequence[int] | None = None) -> int:
        """The runs of ``group`` (of ``seeds``, if given) that never completed a greedy loop."""
        return sum(
            j.value("first_greedy_loop_learn_step") is None
            for j in jobs
            if j.finished and j.group == group and (seeds is None or j.seed in seeds)
        )

    def rows(group: str) -> np.ndarray:
        """(learning steps to the first loop or the end, completed) of each finished run of ``group``."""
        return np.array(
            [[float(j.value(TO_LOOP)), float(j.value("first_greedy_loop_learn_step") is not None)]
             for j in jobs if j.finished and j.group == group and j.value(TO_LOOP) is not None]
        ).reshape(-1, 2)  # fmt: skip

    def steps_claim(label: str, paper: str, num: str, den: str, claimed: float, paired: bool) -> Claim:
        """The geometric-mean ratio of learning steps to the first greedy loop (censored runs at their end),
        num / den: exp of the mean log ratio, the estimand the power analysis plans for (seeds_for_power)."""
        a, b = _by_seed(jobs, den, TO_LOOP), _by_seed(jobs, num, TO_LOOP)
        op = f"geometric-mean ratio of {CENSORED}, {num} / {den}"
        if paired:
            seeds = sorted(set(a) & set(b))
            x, y = np.array([a[s] for s in seeds]), np.array([b[s] for s in seeds])
            if len(seeds) == 0:
                return Claim(label, paper, op, math.nan, None, "0 pairs", claimed, "<", "paired", "no pairs")
            d = np.log(y) - np.log(x)
            ratio, ci = stratified_bootstrap_ci([d], lambda q: float(np.exp(q.mean())), resamples=resamples, seed=seed)
            below, above, p = sign_test(x, y)
            bound = censoring_bound(censored(num, seeds), censored(den, seeds))
            test = (
                f"paired by seed: bootstrap of pairs; sign test (exact under censoring) {above} faster / {below} "
                f"slower, p = {p:.2g}"
            )
            n = above + below  # the sign test one-sided each way: exact whatever the censoring
            by_sign = (
                direction_by_test(binomial_p(above, n, 0.5, "greater"), binomial_p(below, n, 0.5, "greater"))
                if n
                else None
            )
            return Claim(
                label, paper, op, ratio, ci, f"{len(seeds)} pairs", claimed, "<", test, few(x, y),
                seeds_for_power(x, y, paired=True, ratio=claimed), (len(seeds),), bound, direction_test=by_sign,
            )  # fmt: skip
        x, y = np.array(list(a.values())), np.array(list(b.values()))
        if len(x) == 0 or len(y) == 0:
            return Claim(label, paper, op, math.nan, None, f"{len(y)} / {len(x)}", claimed, "<", "unpaired", "no runs")
        ratio, ci = stratified_bootstrap_ci(
            [y, x], lambda q, r: float(np.exp(np.log(q).mean() - np.log(r).mean())), resamples=resamples, seed=seed
        )
        bound = censoring_bound(censored(num), censored(den))
        test = "unpaired: stratified bootstrap of each group's runs"
        by_gehan = None
        if bound == NEITHER:
            sooner, later = gehan_test(rows(num), rows(den), resamples=resamples, seed=seed)
            by_gehan = direction_by_test(sooner, later)
            test += (
                f"; Gehan's permutation test (censoring-exact): {num} sooner p = {sooner:.2g}, later p = {later:.2g}"
            )
        return Claim(
            label, paper, op, ratio, ci, f"{len(y)} / {len(x)}", claimed, "<", test, few(x, y),
            seeds_for_power(x, y, paired=False, ratio=claimed), (len(y), len(x)), bound, direction_test=by_gehan,
        )  # fmt: skip

    def completion_claim() -> Claim:
        num, den = v("mu05", "greedy_loop_completed"), v("dqn", "greedy_loop_completed")
        k1, n1, k2, n2 = int(sum(num)), len(num), int(sum(den)), len(den)
        if not n1 or not n2:
            return Claim("(d')", "ratio < 1", "completion", math.nan, None, f"{n1} / {n2}", None, "<", "", "no runs")
        p = fisher_exact(k1, n1, k2, n2)
        (lo1, hi1), (lo2, hi2) = clopper_pearson(k1, n1), clopper_pearson(k2, n2)
        ratio = (k1 / n1) / (k2 / n2) if k2 else math.nan
        # The verdict's interval: the ratio's bounds from two exact 97.5% intervals, at least 95% together
        # (Bonferroni); the rates are shown with their own 95% intervals.
        (b_lo1, b_hi1), (b_lo2, b_hi2) = clopper_pearson(k1, n1, 0.975), clopper_pearson(k2, n2, 0.975)
        ci = (b_lo1 / b_hi2 if b_hi2 else math.nan, b_hi1 / b_lo2 if b_lo2 else math.inf)
        test = (
            f"completion {k1}/{n1} [{lo1:.0%}, {hi1:.0%}] against {k2}/{n2} [{lo2:.0%}, {hi2:.0%}] (exact); "
            f"Fisher's exact test p = {p:.2g}"
        )
        return Claim(
            "(d') μ = 0.5 disturbs later learning: fewer completed patrols",
            "ratio < 1",
            "greedy loop-completion rate at the end of training, mu05 / dqn",
            ratio,
            ci,
            f"{n1} / {n2}",
            None,
            "<",
            test,
            few(num, den),
            None,  # the paper gives no size for this claim: no effect of interest to plan for
            (n1, n2),
        )

    auc = loss_auc(jobs, ["mu05", "dqn"])
    return [
        steps_claim(
            "(a) changeable μ trains ~40% faster than μ = 1e-6",
            "total training steps 3100 / 5500 = 0.56",
            "changeable",
            "mu1e6",
            3100 / 5500,
            paired=True,
        ),
        steps_claim(
            "(b) the improved algorithm (μ = 0.5) trains ~30% faster than DQN",
            "total training steps 1800 / 2600 = 0.69",
            "mu05",
            "dqn",
            1800 / 2600,
            paired=False,
        ),
        ratio_claim(
            "(c) its average loss is ~25% smaller under the same training times",
            "ratio ≈ 0.75 (Table 2 says the opposite: 0.040/0.030 = 1.33)",
            f"mean loss over learning steps 1..{LOSS_HORIZON} (a fixed horizon), mu05 / dqn",
            auc["mu05"],
            auc["dqn"],
            0.75,
            "<",
        ),
        ratio_claim(
            "(d) μ = 0.5 disturbs later learning: worse late loss",
            "ratio > 1",
            "final loss (mean of the last 100 learning steps), mu05 / dqn",
            v("mu05", "final_loss"),
            v("dqn", "final_loss"),
            None,
            ">",
            "but confounded by scale: a TD loss grows with the size of the values it fits (Q* reaches "
            "mu / (1 - gamma) = 5 at mu = 0.5, about 1 at mu = 0), so a larger loss need not mean worse learning; "
            "(d') is the scale-free test",
        ),
        completion_claim(),
    ]


TO_LOOP = "learn_steps_to_loop_or_end"
CENSORED = "learning steps to the first greedy loop (a run that never completed one: censored at its end)"
