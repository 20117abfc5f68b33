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

from dqn_patrol.analysis.jobs import LOSS_HORIZON, Job, group_values
from dqn_patrol.analysis.stats import (
    bootstrap_ratio,
    clopper_pearson,
    fisher_exact,
    seeds_for_power,
    sign_test,
    small_sample_warning,
    stratified_bootstrap_ci,
)

MIN_SEEDS = 5  # an arm with fewer runs gets no verdict: a bootstrap of 2-4 runs resamples a handful of sets


def verdict(ci: tuple[float, float] | None, claimed: float | None, direction: str) -> str:
    """Supported when the interval excludes 1 on the claimed side; not supported when it lies on the other side
    or excludes the claimed value while holding 1; inconclusive when it holds both (or is undefined)."""
    if ci is None or not all(math.isfinite(v) for v in ci):
        return "inconclusive (too few runs)"
    lo, hi = ci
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
    bound: str = ""  # "a lower bound" etc. where censored runs make the ratio one (censoring_bound)
    caveat: str = ""  # what the verdict must be read with (a confound)

    @property
    def verdict(self) -> str:
        if self.arm_sizes and min(self.arm_sizes) < MIN_SEEDS:
            return f"too few seeds for a verdict (n = {min(self.arm_sizes)} < {MIN_SEEDS})"
        said = verdict(self.ci, self.claimed, self.direction)
        return f"{said}; {self.caveat}" if self.caveat else said


def loss_auc(jobs: Sequence[Job], groups: Sequence[str]) -> dict[str, list[float]]:
    """Per group, each run's mean loss over learning steps 1..LOSS_HORIZON (runs that stopped before it have none)."""
    return {g: group_values(jobs, g, "loss_auc") for g in groups}


def censoring_bound(num_censored: int, den_censored: int) -> str:
    """What a ratio num / den of times with censored runs counted at their end is: a run censored in the numerator
    can only be slower (the ratio a lower bound), one in the denominator only make it smaller (an upper bound)."""
    if num_censored and den_censored:
        return "censored runs in both arms: neither bound"
    if num_censored:
        return "a lower bound"
    if den_censored:
        return "an upper bound"
    return ""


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
            needed=seeds_for_power(den, num, paired=False, ratio=claimed), arm_sizes=(len(num), len(den)),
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
            return Claim(
                label, paper, op, ratio, ci, f"{len(seeds)} pairs", claimed, "<", test, few(x, y),
                seeds_for_power(x, y, paired=True, ratio=claimed), (len(seeds),), bound,
            )  # fmt: skip
        x, y = np.array(list(a.values())), np.array(list(b.values()))
        if len(x) == 0 or len(y) == 0:
            return Claim(label, paper, op, math.nan, None, f"{len(y)} / {len(x)}", claimed, "<", "unpaired", "no runs")
        ratio, ci = stratified_bootstrap_ci(
            [y, x], lambda q, r: float(np.exp(np.log(q).mean() - np.log(r).mean())), resamples=resamples, seed=seed
        )
        test = "unpaired: stratified bootstrap of each group's runs"
        bound = censoring_bound(censored(num), censored(den))
        return Claim(
            label, paper, op, ratio, ci, f"{len(y)} / {len(x)}", claimed, "<", test, few(x, y),
            seeds_for_power(x, y, paired=False, ratio=claimed), (len(y), len(x)), bound,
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
