"""The claims of section 4.3, each measured as a ratio of group means with a bootstrap interval, and its verdict."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from dqn_patrol.analysis.jobs import Job, group_values
from dqn_patrol.analysis.stats import bootstrap_ratio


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

    @property
    def verdict(self) -> str:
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


def claims(jobs: Sequence[Job], resamples: int, seed: int) -> list[Claim]:
    """Section 4.3's claims, each as a ratio of group means with a bootstrap interval."""

    def ratio_claim(
        label: str, paper: str, op: str, num: list[float], den: list[float], claimed: float | None, direction: str
    ) -> Claim:
        r, ci = bootstrap_ratio(num, den, resamples=resamples, seed=seed)
        return Claim(label, paper, op, r, ci, f"{len(num)} / {len(den)}", claimed, direction)

    def v(group: str, key: str) -> list[float]:
        return group_values(jobs, group, key)

    common, horizon = mean_loss_common_horizon(jobs, ["mu05", "dqn"])
    censored = "learning steps to the first greedy loop (a run that never completed one: its total, a lower bound)"
    return [
        ratio_claim(
            "(a) changeable μ converges ~40% faster than μ = 1e-6",
            "ratio ≈ 0.6 (Table 2: 600/750 = 0.8)",
            "convergence steps, changeable / mu1e6",
            v("changeable", "convergence_step"),
            v("mu1e6", "convergence_step"),
            0.6,
            "<",
        ),
        ratio_claim(
            "(b) the improved algorithm (μ = 0.5) converges ~30% faster than DQN",
            "ratio ≈ 0.7 (Table 2: 1500/2000 = 0.75)",
            "convergence steps, mu05 / dqn",
            v("mu05", "convergence_step"),
            v("dqn", "convergence_step"),
            0.7,
            "<",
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
        ratio_claim(
            "(d') μ = 0.5 disturbs later learning: fewer completed patrols",
            "ratio < 1",
            "greedy loop-completion rate at the end of training, mu05 / dqn",
            v("mu05", "greedy_loop_completed"),
            v("dqn", "greedy_loop_completed"),
            None,
            "<",
        ),
        ratio_claim(
            "(a') as (a), task-level: learning steps to the first greedy loop",
            "ratio ≈ 0.6",
            f"{censored}, changeable / mu1e6",
            v("changeable", "learn_steps_to_loop_or_end"),
            v("mu1e6", "learn_steps_to_loop_or_end"),
            0.6,
            "<",
        ),
        ratio_claim(
            "(b') as (b), task-level: learning steps to the first greedy loop",
            "ratio ≈ 0.7",
            f"{censored}, mu05 / dqn",
            v("mu05", "learn_steps_to_loop_or_end"),
            v("dqn", "learn_steps_to_loop_or_end"),
            0.7,
            "<",
        ),
    ]
