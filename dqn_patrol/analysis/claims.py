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

from dqn_patrol.analysis.jobs import Job, group_values
from dqn_patrol.analysis.stats import (
    bootstrap_ratio,
    clopper_pearson,
    fisher_exact,
    paired_median_ratio,
    seeds_for_power,
    seeds_for_power_proportions,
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
    needed: int | None = None  # seeds per arm (pairs) to find the measured effect, 80% power (stats.seeds_for_power)
    arm_sizes: tuple[int, ...] = ()  # runs in each arm (pairs: one arm); below MIN_SEEDS, no verdict

    @property
    def verdict(self) -> str:
        if self.arm_sizes and min(self.arm_sizes) < MIN_SEEDS:
            return f"too few seeds for a verdict (n = {min(self.arm_sizes)} < {MIN_SEEDS})"
        return verdict(self.ci, self.claimed, self.direction)


def mean_loss_common_horizon(jobs: Sequence[Job], groups: Sequence[str]) -> tuple[dict[str, list[float]], int]:
    """Per group, each run's mean loss over learning steps 1..T, T the shortest curve among the groups' runs."""
    runs = [j for j in jobs if j.finished and j.group in groups and j.losses is not None and len(j.losses)]
    if not runs:
        return {g: [] for g in groups}, 0
    horizon = min(len(j.losses) for j in runs if j.losses is not None)
    out: dict[str, list[float]] = {g: [] for g in groups}
    for j in runs:
        assert j.losses is not None
        out[j.group].append(float(j.losses[:horizon].mean()))
    return out, horizon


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
        label: str, paper: str, op: str, num: list[float], den: list[float], claimed: float | None, direction: str
    ) -> Claim:
        r, ci = bootstrap_ratio(num, den, resamples=resamples, seed=seed)
        return Claim(
            label,
            paper,
            op,
            r,
            ci,
            f"{len(num)} / {len(den)}",
            claimed,
            direction,
            warning=few(num, den),
            needed=seeds_for_power(den, num, paired=False),
            arm_sizes=(len(num), len(den)),
        )

    def few(*arms: ArrayLike) -> str | None:
        return small_sample_warning(*arms) if min(np.size(a) for a in arms) < 5 else None

    def censoring(group: str) -> str:
        runs = [j for j in jobs if j.finished and j.group == group]
        n = sum(j.value("first_greedy_loop_learn_step") is None for j in runs)
        return f"; {group}: all {n} runs censored, so the ratio is a bound" if runs and n == len(runs) else ""

    def steps_claim(label: str, paper: str, num: str, den: str, claimed: float, paired: bool) -> Claim:
        """Median learning steps to the first greedy loop (censored runs at their end), num / den."""
        a, b = _by_seed(jobs, den, TO_LOOP), _by_seed(jobs, num, TO_LOOP)
        op = f"median {CENSORED}, {num} / {den}"
        note = censoring(num) + censoring(den)
        if paired:
            seeds = sorted(set(a) & set(b))
            x, y = np.array([a[s] for s in seeds]), np.array([b[s] for s in seeds])
            if len(seeds) == 0:
                return Claim(label, paper, op, math.nan, None, "0 pairs", claimed, "<", "paired", "no pairs")
            ratio, ci = paired_median_ratio(x, y, resamples=resamples, seed=seed)
            below, above, p = sign_test(x, y)
            test = f"paired by seed: bootstrap of pairs; sign test {above} faster / {below} slower, p = {p:.2g}{note}"
            return Claim(
                label,
                paper,
                op,
                ratio,
                ci,
                f"{len(seeds)} pairs",
                claimed,
                "<",
                test,
                few(x, y),
                seeds_for_power(x, y, paired=True),
                (len(seeds),),
            )
        x, y = np.array(list(a.values())), np.array(list(b.values()))
        if len(x) == 0 or len(y) == 0:
            return Claim(label, paper, op, math.nan, None, f"{len(y)} / {len(x)}", claimed, "<", "unpaired", "no runs")
        ratio, ci = stratified_bootstrap_ci(
            [y, x], lambda q, r: float(np.median(q) / np.median(r)), resamples=resamples, seed=seed
        )
        test = f"unpaired: stratified bootstrap of each group's runs{note}"
        return Claim(
            label, paper, op, ratio, ci, f"{len(y)} / {len(x)}", claimed, "<", test, few(x, y),
            seeds_for_power(x, y, paired=False), (len(y), len(x)),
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
            seeds_for_power_proportions(k2, n2, k1, n1),
            (n1, n2),
        )

    common, horizon = mean_loss_common_horizon(jobs, ["mu05", "dqn"])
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
            f"mean loss over learning steps 1..{horizon} (the shortest curve of both), mu05 / dqn",
            common["mu05"],
            common["dqn"],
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
        ),
        completion_claim(),
    ]


TO_LOOP = "learn_steps_to_loop_or_end"
CENSORED = "learning steps to the first greedy loop (a run that never completed one: censored at its end)"
