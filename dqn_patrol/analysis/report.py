"""The text outputs: ``runs.csv`` (one row per job) and ``table2.md`` (Table 2 beside the paper's, each group on
the task's measures, the claims of section 4.3 with their verdicts, the failed jobs, the figures)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.analysis.claims import TO_LOOP, claims, loss_auc
from dqn_patrol.analysis.jobs import LOSS_HORIZON, Job
from dqn_patrol.analysis.paper import PAPER_HEADER, paper_cell
from dqn_patrol.analysis.rows import typed
from dqn_patrol.analysis.stats import bootstrap_mean, clopper_pearson, stratified_bootstrap_ci
from dqn_patrol.analysis.sweep import relative
from dqn_patrol.analysis.table import TABLE_METRICS, format_cell, summarise
from dqn_patrol.convergence import DROP_FRAC, RTOL, TAIL_FRAC, WINDOW

DERIVED_COLUMNS = (
    "convergence_step", "loss_at_convergence", "learning_steps", "learn_steps_to_loop_or_end", "loss_auc", "loss_t90",
)  # fmt: skip


def runs_csv(jobs: Sequence[Job], sweep: Path) -> str:
    """One row per job, finished or failed: how it ran, its derived values, then every metric any run has."""
    metric_keys = sorted({k for j in jobs if j.metrics for k in j.metrics})
    head = ["job", "status", "group", "variant", "seed", "overrides", "max_env_steps", "note", *DERIVED_COLUMNS]
    head += [k for k in metric_keys if k not in head]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for j in jobs:
        base: dict[str, Any] = {
            "job": relative(j.path, sweep),
            "status": "finished" if j.finished else "failed",
            "group": j.group,
            "variant": j.variant,
            "seed": j.seed,
            "overrides": " ".join(j.overrides),
            "max_env_steps": j.max_env_steps,
            "note": j.reason,
        }
        row = [base[k] if k in base else j.value(k) for k in head]
        w.writerow(["" if x is None else x for x in row])
    return buf.getvalue()


RUN_COLUMNS = ("job", "status", "group", "variant", "seed", "overrides", "max_env_steps", "note")


def jobs_from_runs_csv(text: str, sweep: Path) -> list[Job]:
    """The jobs of a ``runs.csv`` (as :func:`runs_csv` wrote it), each metric and derived value typed back: what
    every number of table2.md is computed from, so the committed runs.csv rebuilds the committed table2.md."""
    jobs = []
    for row in csv.DictReader(io.StringIO(text)):
        values = {k: typed(v) for k, v in row.items() if k not in RUN_COLUMNS}
        finished = row["status"] == "finished"
        metrics = {k: v for k, v in values.items() if k not in DERIVED_COLUMNS} if finished else None
        if metrics is not None:  # metrics.json held only the keys it wrote: a blank cell is another run's key
            metrics = {k: v for k, v in metrics.items() if v is not None or k in NULLABLE_METRICS}
        jobs.append(
            Job(
                path=sweep / row["job"],
                overrides=row["overrides"].split(),
                variant=row["variant"] or None,
                seed=typed(row["seed"]),
                metrics=metrics,
                reason=row["note"],
                max_env_steps=typed(row["max_env_steps"]),
                group=row["group"],
                derived={k: values.get(k) for k in DERIVED_COLUMNS} if finished else {},
            )
        )
    return jobs


# Metrics that a run writes as null (JSON) when undefined; a blank cell of any other metric means "not written".
NULLABLE_METRICS = frozenset(
    {"first_greedy_loop_learn_step", "first_greedy_loop_env_step", "first_greedy_loop_time_s",
     "first_exploring_loop_learn_step", "mu_switch_step", "convergence_step", "loss_at_convergence"}
)  # fmt: skip


def _md_row(label: str, cells: Sequence[str]) -> str:
    return f"| {label} | " + " | ".join(cells) + " |"


def _budgets(jobs: Sequence[Job], group: str) -> str:
    caps = sorted({j.max_env_steps for j in jobs if j.group == group}, key=lambda c: (c is None, c or 0))
    return ", ".join("none" if c is None else str(c) for c in caps)


def _stop_reasons(jobs: Sequence[Job], group: str) -> str:
    counts: dict[str, int] = {}
    for j in jobs:
        if j.group == group:
            key = str(j.value("stop_reason")) if j.finished else "failed"
            counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k}: {n}" for k, n in sorted(counts.items()))


def _intro(jobs: Sequence[Job], sweep: Path, resamples: int, seed: int) -> list[str]:
    finished = sum(j.finished for j in jobs)
    return [
        "# Table 2: ours beside the paper's",
        "",
        f"Sweep `{sweep}`: {finished} runs finished, {len(jobs) - finished} failed.",
        f"Cells: mean [95% percentile bootstrap interval, {resamples} resamples, seed {seed}] (runs with a value /"
        " finished runs). Paper rows are Table 2 of Zheng et al. (2022). Operation time: a run's own wall time, or"
        " in a batched job (`train.num_seeds`) the seed's share of the batch's wall time (reproduction note 12,"
        " docs/reproduction.md); neither is comparable with the paper's seconds.",
    ]


def _table_section(jobs: Sequence[Job], groups: Sequence[str], resamples: int, seed: int) -> list[str]:
    table = summarise(jobs, groups, resamples, seed)
    lines = [
        "| | " + " | ".join(groups) + " |",
        "|---|" + "---|" * len(groups),
        _md_row("paper column", [PAPER_HEADER.get(g, "(ablation)") for g in groups]),
    ]
    for m in TABLE_METRICS:
        lines.append(_md_row(f"{m.label}, ours", [format_cell(table[m.key][g], m.fmt) for g in groups]))
        if m.paper_key:
            lines.append(_md_row(f"{m.label}, paper", [paper_cell(g, m.paper_key) for g in groups]))
    lines.append(_md_row("Env-step budget", [_budgets(jobs, g) for g in groups]))
    lines.append(_md_row("Stop reasons", [_stop_reasons(jobs, g) for g in groups]))
    return [
        *lines,
        "",
        "Convergence step: first learning step after which the moving average of the loss over "
        f"{WINDOW} steps stays within max({RTOL:g} × L, {DROP_FRAC:g} × (peak − L)) of its final level L (the "
        f"median of its last {TAIL_FRAC:.0%}); undefined for a curve that never settles or is shorter than "
        f"{3 * WINDOW} steps (`dqn_patrol/convergence.py`). Loss at convergence: mean loss from there to the end. "
        "A run capped by its env-step budget has total training steps at the cap and no first greedy loop.",
    ]


def _fmt_ci(ci: tuple[float, float] | None) -> str:
    return f"[{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "n/a"


PRACTICAL_SEEDS = 1000  # past this many seeds a group, the report calls an effect too small to decide


def _claims_section(jobs: Sequence[Job], resamples: int, seed: int) -> list[str]:
    lines = [
        "## Claims of section 4.3",
        "",
        'Each claim on the column its percentage came from: the paper\'s "about 40%" and "about 30% faster" are'
        " its total-training-steps ratios (3100 / 5500, 1800 / 2600), tested here on learning steps to the first"
        " greedy loop, the task's own measure, with runs that never completed one censored at their end. The"
        " test column says how each interval was made (changeable μ and μ = 1e-6 share each seed's run up to the"
        " switch: pairs). Times are compared by their geometric-mean ratio (the exp of the mean log ratio); where"
        " censored runs enter it, the ratio is labelled the bound it is. Verdict: supported when the interval"
        " excludes 1 on the claimed side; not supported when it lies on the other side, or holds 1 but excludes the"
        " claimed value; inconclusive otherwise. Seeds for 80% power: how many seeds per arm (pairs, for a paired"
        " claim) a test of the mean log ratio needs to find the paper's claimed ratio, the smallest effect of"
        " interest, 4 times in 5 at the 5% level, from the measured spread; n/a where the paper gives no size. A"
        " planning figure for a new run, fixed before it: adding seeds to this one after looking at it would bias"
        " its verdict.",
        "",
        "| Claim | Paper | Ours: measured as | Ratio | 95% CI | n | Claimed value in CI | Test | Verdict | Seeds for"
        " 80% power |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    warnings = []
    found = claims(jobs, resamples, seed)
    for c in found:
        inside = "" if c.claimed is None or c.ci is None else ("yes" if c.ci[0] <= c.claimed <= c.ci[1] else "no")
        ratio = f"{c.ratio:.3g}" if math.isfinite(c.ratio) else "n/a"
        ratio += f" ({c.bound})" if c.bound else ""
        lines.append(
            f"| {c.label} | {c.paper} | {c.operationalisation} | {ratio} | {_fmt_ci(c.ci)} | {c.n} | {inside} | "
            f"{c.test} | {c.verdict} | {c.needed or 'n/a'} |"
        )
        if c.warning:
            warnings.append(f"- {c.label.split(' ', 1)[0]}: {c.warning}.")
    if warnings:
        lines += ["", "**Too few runs for some intervals:**", "", *warnings]
    n = max((int(c.n.split()[0]) for c in found if c.n.split()[0].isdigit()), default=0)
    short = [c for c in found if c.needed and c.needed > n]
    if not short:
        lines += ["", f"**Seeds:** {n} a group, at least what each claim needs for 80% power at its claimed effect."]
    for c in short:
        tag = c.label.split(" ", 1)[0]
        lines += [
            "",
            f"**Seeds:** {tag} would need about {c.needed} seeds a group for 80% power at the paper's claimed effect, "
            f"with {n} here: a new run planned at that size before it starts (`make table2 SEEDS={c.needed}` into a "
            "fresh sweep dir), not more seeds added to this one.",
        ]
    return lines


def _measures_section(jobs: Sequence[Job], groups: Sequence[str], resamples: int, seed: int) -> list[str]:
    """Each group on the measures the claims are tested on: completion with its exact interval, learning steps
    to the first greedy loop (Kaplan-Meier median, censored IQM) and the loss to a common horizon (AUC, t90)."""
    from dqn_patrol.analysis.censored import censored_iqm, km_median
    from dqn_patrol.analysis.stats import iqm

    common = loss_auc(jobs, list(groups))
    rows: dict[str, list[str]] = {
        "Greedy loop completed [exact 95% CI]": [],
        "Steps to first greedy loop: Kaplan-Meier median": [],
        "Steps to first greedy loop: IQM, censored at the end [95% CI]": [],
        f"Loss AUC, learning steps 1..{LOSS_HORIZON} [95% CI] (runs that reached it)": [],
        "Loss t90: median (runs where defined)": [],
    }
    keys = list(rows)
    for g in groups:
        runs = [j for j in jobs if j.finished and j.group == g]
        completed = sum(bool(j.value("greedy_loop_completed")) for j in runs)  # the patrol at the end
        timed = [j for j in runs if j.value(TO_LOOP) is not None]
        times = np.array([float(j.value(TO_LOOP)) for j in timed])
        observed = np.array([j.value("first_greedy_loop_learn_step") is not None for j in timed])
        lo, hi = clopper_pearson(completed, len(runs)) if runs else (math.nan, math.nan)
        rows[keys[0]].append(f"{completed}/{len(runs)} [{lo:.0%}, {hi:.0%}]" if runs else "—")
        median = km_median(times, observed) if times.size else None
        rows[keys[1]].append(f"{median:.0f}" if median is not None else "not reached")
        if times.size:
            value, ci = stratified_bootstrap_ci([times], iqm, resamples=resamples, seed=seed)
            bound = " (lower bound)" if censored_iqm(times, observed).lower_bound else ""
            where = f" [{ci[0]:.0f}, {ci[1]:.0f}]" if ci else ""
            rows[keys[2]].append(f"{value:.0f}{where}{bound}")
        else:
            rows[keys[2]].append("—")
        aucs = common.get(g, [])
        mean, ci = bootstrap_mean(aucs, resamples=resamples, seed=seed)
        rows[keys[3]].append(f"{mean:.3g} {_fmt_ci(ci)} ({len(aucs)}/{len(runs)})" if aucs else f"— (0/{len(runs)})")
        defined = [j.value("loss_t90") for j in runs if j.value("loss_t90") is not None]
        rows[keys[4]].append(
            f"{np.median(defined):.0f} ({len(defined)}/{len(aucs)})" if defined else f"— (0/{len(aucs)})"
        )
    return [
        "## On the task's measures",
        "",
        "The measures the claims are tested on, per group. Completion: the greedy patrol at the end of training, "
        "exact (Clopper-Pearson) interval. Learning steps to the first greedy loop: a run that never completed one "
        "is right-censored at its end; the Kaplan-Meier median is the first step by which half the runs have "
        "completed one, and the IQM (Agarwal et al. 2021) counts censored runs at their end, a lower bound when "
        "some fall inside its middle half (stratified-bootstrap interval). Loss: every run's curve over a fixed "
        f"horizon, learning steps 1..{LOSS_HORIZON} (a run that stopped before it has no value); AUC is its mean "
        "loss, t90 the step by which the smoothed loss has made 90% of its drop and stays there "
        "(`dqn_patrol/analysis/losscurve.py`; undefined for a curve with no drop).",
        "",
        "| | " + " | ".join(groups) + " |",
        "|---|" + "---|" * len(groups),
        *(_md_row(label, cells) for label, cells in rows.items()),
    ]


def slurm_states(sweep: Path) -> dict[Path, str]:
    """Job dir -> "STATE (job ID)" from ``slurm_jobs.tsv`` (cluster/slurm/sweep_jobs.py), where a sweep ran on
    Slurm; empty otherwise. Plain text: nothing read from a sweep dir can run code."""
    table = sweep / "slurm_jobs.tsv"
    if not table.is_file():
        return {}
    states = {}
    for line in table.read_text().splitlines()[1:]:
        parts = line.split("\t")
        if len(parts) == 3:
            states[sweep / parts[0]] = f"{parts[2]} (job {parts[1]})"
    return states


def _failed_section(jobs: Sequence[Job], sweep: Path, slurm: dict[Path, str]) -> list[str]:
    """The failed jobs (with their Slurm states, :func:`slurm_states`), then the finished runs that carry a note
    (e.g. no readable loss curve)."""
    failed = [j for j in jobs if not j.finished]
    lines = ["## Failed jobs", ""]
    if failed:
        lines += ["| Job | Group | Overrides | Why |", "|---|---|---|---|"]
        for j in failed:
            state = next((s for d, s in slurm.items() if j.path == d or d in j.path.parents), None)
            why = f"{j.reason}; Slurm: {state}" if state else j.reason
            lines.append(f"| `{relative(j.path, sweep)}` | {j.group} | `{' '.join(j.overrides)}` | {why} |")
    else:
        lines.append("None.")
    notes = [j for j in jobs if j.finished and j.reason]
    if notes:
        lines += ["", "Finished runs with a note:", ""]
        lines += [f"- `{relative(j.path, sweep)}`: {j.reason}" for j in notes]
    return lines


def _figures_section(route: str) -> list[str]:
    return [
        "## Figures",
        "",
        "- `loss_curves.png`: Figures 7 and 8, loss vs learning step per group (median, interquartile band).",
        "- `metrics.png`: the metrics above with their intervals, the paper's values as red crosses.",
        f"- `route.png`: Figure 9, {route}.",
    ]


def table2_markdown(
    jobs: Sequence[Job],
    groups: Sequence[str],
    sweep: Path,
    resamples: int,
    seed: int,
    route: str,
    slurm: dict[Path, str] | None = None,
) -> str:
    """The whole of ``table2.md``; ``route`` says what ``route.png`` shows, or why it was not drawn; ``slurm`` the
    Slurm states of the sweep's jobs (default: read from the sweep dir)."""
    sections = [
        _intro(jobs, sweep, resamples, seed),
        _table_section(jobs, groups, resamples, seed),
        _measures_section(jobs, groups, resamples, seed),
        _claims_section(jobs, resamples, seed),
        _failed_section(jobs, sweep, slurm_states(sweep) if slurm is None else slurm),
        _figures_section(route),
    ]
    return "\n\n".join("\n".join(s) for s in sections) + "\n"
