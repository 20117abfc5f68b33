"""Any sweeps side by side: runs grouped by their overrides, each measure's IQM with its interval, the probability of
improvement between groups and the learning curves, with the statistics code of Table 2 (``stats``, ``censored``).

A group is the set of overrides that change what is trained (``agent.lr=0.001 algo=double``); the seed, the
launcher's and the display's keys do not split one. Runs of the same group in several sweep dirs are pooled.
"""

from __future__ import annotations

import csv
import functools
import io
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.analysis.censored import (
    censored_improvement,
    censored_iqm,
    km_median,
    probability_of_improvement_ci,
)
from dqn_patrol.analysis.claims import MIN_SEEDS
from dqn_patrol.analysis.curves import CURVE_RESAMPLES, iqm_band, scalar_curves
from dqn_patrol.analysis.figures import axes_grid
from dqn_patrol.analysis.jobs import Job
from dqn_patrol.analysis.stats import RESAMPLES, clopper_pearson, iqm, stratified_bootstrap_ci
from dqn_patrol.analysis.sweep import load_sweep

# Overrides that leave what is trained as it is: which seed, how many seeds a job batches, where and how visibly it
# runs. Every other override (budgets included) makes a group of its own.
NOT_A_GROUP_KEY = frozenset(
    {
        "seed",
        "train.num_seeds",
        "device",
        "train.progress",
        "train.checkpoint_every",
        "train.checkpoint_every_s",
        "train.log_every",
        "train.log_stats_every",
    }
)
MAX_PAIRS_GROUPS = 6  # up to this many groups, every pair; past it, each group against the first (the baseline)


@dataclass(frozen=True)
class Measure:
    key: str
    label: str
    better: str  # "higher", "lower" or "" (no direction: no probability of improvement)
    kind: str = "value"  # "value" (IQM), "share" (a bool: k/n, exact interval) or "time" (censored at env_steps)


MEASURES = (
    Measure("greedy_loop_completed", "greedy loop completed at the end", "higher", "share"),
    Measure("greedy_segments_reached", "segments reached by the final greedy patrol", "higher"),
    Measure("first_greedy_loop_env_step", "env steps to the first greedy loop", "lower", "time"),
    Measure("best_greedy_loop_completed", "best evaluated weights: greedy loop completed", "higher", "share"),
    Measure("final_score", "final weights' greedy score", "higher"),
    Measure("best_score", "best evaluated weights' greedy score", "higher"),
    Measure("final_loss", "final loss (mean of the last learning steps)", ""),
)
LOOP = MEASURES[2]  # the env steps to the first greedy loop: also drawn as the share of runs with one


def group_of(overrides: Sequence[str], common: frozenset[str] = frozenset()) -> str:
    """The overrides that change what is trained, less those ``common`` to every run, sorted and joined: a group's
    name (``defaults`` when none)."""
    return " ".join(sorted(trained_overrides(overrides) - common)) or "defaults"


def trained_overrides(overrides: Sequence[str]) -> frozenset[str]:
    """The overrides that change what is trained, each as Hydra writes a sweep's (``false`` and ``False``, ``1e-3``
    and ``0.001`` are one value), so a single run and a sweep's job of one setting pool into one group."""
    return frozenset(canonical(o) for o in overrides if not _ignored(o.split("=", 1)[0].lstrip("+~")))


@functools.cache  # every run of a sweep repeats its overrides: each text parsed once
def canonical(override: str) -> str:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides([override.lstrip("+")])[0]
    except Exception:  # Hydra's parser error: keep the text as it was recorded
        return override.lstrip("+")
    return f"{parsed.get_key_element()}={parsed.get_value_element_as_str()}"


def _ignored(key: str) -> bool:
    return key in NOT_A_GROUP_KEY or key.startswith("hydra")


def load(sweeps: Sequence[Path]) -> list[Job]:
    """Every run and failed job under the sweep dirs, each with its compare group (named by what sets it apart)."""
    jobs = [job for sweep in sweeps for job in load_sweep(sweep)]
    common = shared_overrides(jobs)
    for job in jobs:
        job.group = group_of(job.overrides, common)
    return jobs


def shared_overrides(jobs: Sequence[Job]) -> frozenset[str]:
    """The overrides every job has (a sweep's fixed settings): said once in the report, left out of the names."""
    sets = [trained_overrides(j.overrides) for j in jobs]
    return frozenset.intersection(*sets) if len(sets) > 1 else frozenset()


def groups_in_order(jobs: Sequence[Job]) -> list[str]:
    """Groups in the order their first run appears (the first is the baseline past MAX_PAIRS_GROUPS groups)."""
    return list(dict.fromkeys(j.group for j in jobs if j.finished))


def runs_of(jobs: Sequence[Job], group: str) -> list[Job]:
    """A group's finished runs by seed (the bootstrap's resamples do not depend on the order dirs sort in)."""
    runs = [j for j in jobs if j.finished and j.group == group]
    return sorted(runs, key=lambda j: (j.seed is None, j.seed or 0, str(j.path)))


def present(measure: Measure, jobs: Sequence[Job]) -> bool:
    """Whether any finished run has the measure (a time measure: the key, even when every run is censored)."""
    finished = [j for j in jobs if j.finished and j.metrics is not None]
    if measure.kind == "time":
        return any(measure.key in (j.metrics or {}) for j in finished)
    return any(j.value(measure.key) is not None for j in finished)


def arm(measure: Measure, runs: Sequence[Job]) -> np.ndarray:
    """The measure over ``runs``: values (bools as 0/1), or for a time rows of (env step or its censoring at the
    run's env_steps, observed)."""
    if measure.kind == "time":  # a run with neither (no env_steps in its metrics) is left out
        rows = []
        for j in runs:
            t, end = j.value(measure.key), j.value("env_steps")
            if t is not None or end is not None:
                rows.append((float(t), 1.0) if t is not None else (float(end), 0.0))
        return np.array(rows, dtype=np.float64).reshape(len(rows), 2)
    return np.array([float(j.value(measure.key)) for j in runs if j.value(measure.key) is not None])


def _time_iqm(rows: np.ndarray) -> float:
    return censored_iqm(rows[:, 0], rows[:, 1] > 0).value


def summary_cell(measure: Measure, x: np.ndarray, resamples: int, seed: int) -> str:
    """One table cell: ``k/n [exact CI]`` for a share, else the IQM with its stratified-bootstrap interval (a
    time: its Kaplan-Meier median too, and "lower bound" where censored runs sit inside the IQM's window)."""
    n = len(x)
    if n == 0:
        return "—"
    if measure.kind == "share":
        k = int(x.sum())
        lo, hi = clopper_pearson(k, n)
        return f"{k}/{n} [{lo:.0%}, {hi:.0%}]"
    if measure.kind == "time":
        value, ci = stratified_bootstrap_ci([x], _time_iqm, resamples=resamples, seed=seed)
        bound = " (lower bound)" if censored_iqm(x[:, 0], x[:, 1] > 0).lower_bound else ""
        median = km_median(x[:, 0], x[:, 1] > 0)
        med = f"; KM median {median:.0f}" if median is not None else "; KM median not reached"
        return f"{value:.0f} {_ci(ci, '.0f')}{bound}{med}"
    value, ci = stratified_bootstrap_ci([x], iqm, resamples=resamples, seed=seed)
    return f"{value:.4g} {_ci(ci, '.4g')}"


def _ci(ci: tuple[float, float] | None, fmt: str) -> str:
    return f"[{ci[0]:{fmt}}, {ci[1]:{fmt}}]" if ci else "(one run: no interval)"


def improvement(measure: Measure, a: np.ndarray, b: np.ndarray, resamples: int, seed: int) -> str:
    """P(a run of A does better than a run of B), ties half (Agarwal et al. 2021), with its interval; for a time,
    pairs that censoring leaves undecided count half too (Gehan's scoring: runs may end at different env steps)."""
    if measure.kind == "time":  # fewer env steps is better
        p, ci = stratified_bootstrap_ci([a, b], censored_improvement, resamples=resamples, seed=seed)
        return f"{p:.2f} {_ci(ci, '.2f')}"
    # higher is better: the statistic of "lower is better" on negated values
    p, ci = probability_of_improvement_ci(-a, -b, resamples=resamples, seed=seed)
    return f"{p:.2f} {_ci(ci, '.2f')}"


def pairs(groups: Sequence[str]) -> list[tuple[str, str]]:
    if len(groups) <= MAX_PAIRS_GROUPS:
        return list(itertools.combinations(groups, 2))
    return [(g, groups[0]) for g in groups[1:]]


def report(
    jobs: Sequence[Job], sweeps: Sequence[Path], resamples: int = RESAMPLES, seed: int = 0, curves: bool = True
) -> str:
    """The markdown report: the groups, each measure's table, the probabilities of improvement, the failed runs,
    and (``curves``: the figure was drawn) the curves."""
    groups = groups_in_order(jobs)
    measures = [m for m in MEASURES if present(m, jobs)]
    sizes = {g: len(runs_of(jobs, g)) for g in groups}
    lines = [
        "# Comparison",
        "",
        "Written by `python -m dqn_patrol.compare " + " ".join(str(s) for s in sweeps) + "`.",
        "",
        "Runs are grouped by the overrides that change what is trained (not the seed, the batch size of seeds or "
        "the display). Values: the interquartile mean (IQM, Agarwal et al. 2021) over a group's runs with its 95% "
        "stratified-bootstrap interval; a share: runs that did it, with its exact (Clopper-Pearson) interval; env "
        "steps to the first greedy loop: a run that never completed one counts at its last env step (censored), "
        "so the IQM is a lower bound where such runs sit inside its middle half, beside the Kaplan-Meier median.",
        "",
        "## Groups",
        "",
        "Every run has: "
        + (" ".join(f"`{o}`" for o in sorted(shared_overrides(jobs))) or "no override in common")
        + ".",
        "",
        "| group | runs | failed |",
        "|---|---|---|",
        *(f"| {g} | {sizes[g]} | {sum(1 for j in jobs if not j.finished and j.group == g)} |" for g in groups),
        "",
    ]
    few = [g for g in groups if sizes[g] < MIN_SEEDS]
    if few:
        lines += [
            f"Too few seeds for a verdict in {', '.join(few)} (fewer than {MIN_SEEDS} runs): read their intervals "
            "as descriptions of these runs only.",
            "",
        ]
    lines += ["## Measures", "", "| measure | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for m in measures:
        cells = [summary_cell(m, arm(m, runs_of(jobs, g)), resamples, seed) for g in groups]
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    lines.append("")
    directed = [m for m in measures if m.better and m.kind != "share"]
    if len(groups) > 1 and directed:
        shown = pairs(groups)
        lines += [
            "## Probability of improvement",
            "",
            "P(a run of A does better than a run of B), ties counted half, with its 95% stratified-bootstrap "
            "interval: 0.5 is no difference"
            + ("" if len(groups) <= MAX_PAIRS_GROUPS else f"; each group against {groups[0]}")
            + ". Better is higher, except for env steps, where a pair that censoring leaves undecided (a run without "
            "a loop that ended before the other's came) counts half too (Gehan's scoring).",
            "",
            "| A | B | " + " | ".join(m.label for m in directed) + " |",
            "|---|---|" + "---|" * len(directed),
        ]
        for a, b in shown:
            arms = [(arm(m, runs_of(jobs, a)), arm(m, runs_of(jobs, b))) for m in directed]
            cells = [improvement(m, x, y, resamples, seed) for m, (x, y) in zip(directed, arms, strict=True)]
            lines.append(f"| {a} | {b} | " + " | ".join(cells) + " |")
        lines.append("")
    failed = [j for j in jobs if not j.finished]
    if failed:
        lines += ["## Failed runs", "", *(f"- {j.path}: {j.reason}" for j in failed), ""]
    if curves:
        lines += [
            "## Curves",
            "",
            "Each group's IQM over runs with its 95% stratified-bootstrap band, at the env steps every run of the "
            "group evaluated (a group whose runs stop at their first greedy loop ends with its shortest run); the "
            "share of runs with a greedy loop by each env step, up to the first end of a run without one.",
            "",
            "![curves](curves.png)",
            "",
        ]
    return "\n".join(lines)


def runs_csv(jobs: Sequence[Job]) -> str:
    """One row per run (failed ones too): its dir, group, seed, status and every measure."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "group", "seed", "status", "note", *(m.key for m in MEASURES)])
    for j in jobs:
        values = [j.value(m.key) for m in MEASURES]
        w.writerow(
            [j.path, j.group, j.seed, "finished" if j.finished else "failed", j.reason]
            + ["" if v is None else v for v in values]
        )
    return buf.getvalue()


def curve_tags(jobs: Sequence[Job]) -> dict[str, dict[Path, dict[int, float]]]:
    """The periodic greedy evaluations (TensorBoard's eval/*, standard deviations left out) where runs have
    them, else the training episodes' return: tag -> run dir -> {env step: value}."""
    by_tag: dict[str, dict[Path, dict[int, float]]] = {}
    for j in jobs:
        if not j.finished:
            continue
        curves = scalar_curves(j.path)
        evals = {t: c for t, c in curves.items() if t.startswith("eval/") and not t.endswith("_std")}
        for tag, curve in (evals or {t: c for t, c in curves.items() if t == "train/episode_reward"}).items():
            by_tag.setdefault(tag, {})[j.path] = curve
    return by_tag


def share_horizon(rows: np.ndarray) -> float:
    """How far the share of runs with a loop is known for every run: to the earliest end of a run without one (a
    run that completed one is known to have done so at any later step), else to the last event."""
    censored = rows[rows[:, 1] == 0, 0]
    return float(censored.min()) if censored.size else float(rows[:, 0].max(initial=0.0))


def completion_share(rows: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The share of runs whose first greedy loop came by each env step of ``grid`` (up to :func:`share_horizon`)."""
    done = rows[:, 1] > 0
    return np.array([np.mean(done & (rows[:, 0] <= t)) for t in grid])


def curves_figure(jobs: Sequence[Job], resamples: int = CURVE_RESAMPLES, seed: int = 0) -> Any:
    """One panel per curve: each group's IQM against env steps with its 95% band; for patrol runs also the share of
    runs with a greedy loop by each env step (bootstrap band). ``None`` when there is nothing to draw."""
    groups = groups_in_order(jobs)
    tags = curve_tags(jobs)
    panels: list[str] = [*sorted(tags)] + (["first greedy loop"] if present(LOOP, jobs) else [])
    if not panels:
        return None
    fig, axes = axes_grid(len(panels))
    for ax, panel in zip(axes, panels, strict=True):
        for g in groups:
            runs = runs_of(jobs, g)
            if panel in tags:
                curves = [tags[panel][j.path] for j in runs if j.path in tags[panel]]
                if not curves:
                    continue
                steps, mid, lo, hi = iqm_band(curves, resamples=resamples, seed=seed)
            else:
                x = arm(LOOP, runs)
                if not len(x):
                    continue
                steps = list(np.linspace(0, share_horizon(x), 101))
                mid = completion_share(x, np.asarray(steps))
                lo, hi = _share_band(x, np.asarray(steps), resamples, seed)
            (line,) = ax.plot(steps, mid, label=f"{g} (n={len(runs)})")
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_title(panel if panel in tags else "runs with a greedy loop so far (share)")
        ax.set_xlabel("env steps")
        ax.set_ylabel("IQM over runs" if panel in tags else "share of runs")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _share_band(rows: np.ndarray, grid: np.ndarray, resamples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The 95% percentile-bootstrap band (runs resampled) of :func:`completion_share` on ``grid``."""
    if len(rows) < 2:
        share = completion_share(rows, grid)
        return share, share
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(rows), size=(resamples, len(rows)))
    done = (rows[:, 1] > 0)[:, None] & (rows[:, 0][:, None] <= grid[None, :])  # (runs, grid)
    boot = done[idx].mean(axis=1)  # (resamples, grid)
    lo, hi = np.quantile(boot, [0.025, 0.975], axis=0)
    return lo, hi
