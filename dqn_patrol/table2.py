"""``python -m dqn_patrol.table2 SWEEP_DIR [--out DIR]``: Table 2 and the claims of section 4.3 from a sweep.

Scans ``SWEEP_DIR`` (any depth) for Hydra job directories (those holding ``.hydra/``) and run directories
(those holding ``metrics.json``; a batched ``train.num_seeds`` job holds one per seed below it). A job with no
``metrics.json`` at or below it is a *failed* job: it is listed, with its overrides, in ``table2.md`` and in
``runs.csv``, never dropped. ``convergence_step`` and ``loss_at_convergence`` are taken from ``metrics.json``
where present, otherwise recomputed from ``losses.npy`` with :mod:`dqn_patrol.convergence`.

Runs are grouped into Table 2's columns by variant (dqn = mu 0, mu05, mu1e6, changeable); any other override
that changes what is trained (``env.segments=1``, ``mu=0.25``, ...) makes a row of its own, e.g.
``dqn, env.segments=1``. Seeds, budgets (``train.max_env_steps``), display and launcher overrides do not.

Into ``--out`` (default ``experiments/table2``), each file written beside itself then renamed:

- ``runs.csv``: one row per job (finished or failed) with its metrics and convergence step;
- ``table2.md``: per group the mean and a 95% percentile-bootstrap interval (seeded) of each Table 2 metric
  beside the paper's figure, then each claim of section 4.3 with our ratio, its bootstrap interval and a
  verdict, then the failed jobs;
- ``loss_curves.png`` (Figures 7 and 8: median and interquartile band of the smoothed loss across seeds),
  ``metrics.png`` (Table 2's metrics with their intervals) and ``route.png`` (Figure 9, one changeable run).

Exits 0 when at least one job finished (failed jobs are reported, not fatal), 1 with a one-line error otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dqn_patrol.convergence import (
    DROP_FRAC,
    RTOL,
    TAIL_FRAC,
    WINDOW,
    convergence_step,
    loss_at_convergence,
    moving_average,
    smoothed_steps,
)

METRICS_FILE = "metrics.json"
LOSSES_FILE = "losses.npy"
VARIANT_ORDER = ("dqn", "mu05", "mu1e6", "changeable")
PAPER_HEADER = {"dqn": "μ = 0", "mu05": "μ = 0.5", "mu1e6": "μ = 1e-6", "changeable": "changeable μ"}
PAPER: dict[str, dict[str, float]] = {
    # Table 2 of the paper: operation time (s), convergence steps, total training steps, loss function.
    "dqn": {"operation_time_s": 300, "convergence_step": 2000, "total_training_steps": 2600, "loss": 0.030},
    "mu05": {"operation_time_s": 80, "convergence_step": 1500, "total_training_steps": 1800, "loss": 0.040},
    "mu1e6": {"operation_time_s": 63, "convergence_step": 750, "total_training_steps": 5500, "loss": 0.010},
    "changeable": {"operation_time_s": 35, "convergence_step": 600, "total_training_steps": 3100, "loss": 0.015},
}
# Overrides that change only how long or how visibly a run trains (budgets, the stopping rule, logging), so they do
# not split a Table 2 column (hydra.* never does); the table shows each group's budgets and stop reasons.
RUN_CONTROL_KEYS = frozenset(
    {
        "variant",
        "seed",
        "device",
        "train.progress",
        "train.max_env_steps",
        "train.max_episodes",
        "train.stop_on_loop",
        "train.checkpoint_every",
        "train.num_seeds",
        "train.log_every",
    }
)
RESAMPLES = 10_000
CI_LEVEL = 0.95


# ------------------------------------------------------------------------------------------------ reading


@dataclass
class Job:
    """One run (``metrics`` set) or one failed job (``metrics`` None, ``reason`` says why)."""

    path: Path
    overrides: list[str]
    variant: str | None
    seed: int | None
    metrics: dict[str, Any] | None = None
    reason: str = ""
    losses: np.ndarray | None = None
    max_env_steps: int | None = None
    group: str = ""
    derived: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.metrics is not None

    def value(self, key: str) -> Any:
        """A metric, or a derived value (convergence step, loss at convergence)."""
        if key in self.derived:
            return self.derived[key]
        return None if self.metrics is None else self.metrics.get(key)


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def group_label(variant: str | None, overrides: Sequence[str]) -> str:
    """``dqn`` for a plain variant, ``dqn, env.segments=1`` for an ablation of it."""
    extra = sorted(
        o.lstrip("+")
        for o in overrides
        if not _override_key(o).startswith("hydra") and _override_key(o) not in RUN_CONTROL_KEYS
    )
    return ", ".join([variant or "?", *extra])


def _read_hydra(job_dir: Path) -> tuple[list[str], dict[str, Any]]:
    """The overrides and the (unresolved) config Hydra saved for a job; empty where unreadable."""
    overrides: list[str] = []
    config: dict[str, Any] = {}
    with contextlib.suppress(OSError, yaml.YAMLError):
        overrides = [str(o) for o in yaml.safe_load((job_dir / ".hydra" / "overrides.yaml").read_text()) or []]
    with contextlib.suppress(OSError, yaml.YAMLError):
        loaded = yaml.safe_load((job_dir / ".hydra" / "config.yaml").read_text())
        config = loaded if isinstance(loaded, dict) else {}
    return overrides, config


def _int_or_none(x: Any) -> int | None:
    return x if isinstance(x, int) and not isinstance(x, bool) else None


def _walk(sweep: Path) -> tuple[list[Path], list[Path]]:
    """(Hydra job dirs, run dirs) under ``sweep``, skipping hidden dirs (.hydra, .submitit) and tb/."""
    hydra_dirs, run_dirs = [], []
    for dirpath, dirnames, filenames in os.walk(sweep):
        here = Path(dirpath)
        if ".hydra" in dirnames:
            hydra_dirs.append(here)
        if METRICS_FILE in filenames:
            run_dirs.append(here)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "tb")
    return sorted(hydra_dirs), sorted(run_dirs)


def _nearest_hydra(run_dir: Path, hydra_dirs: set[Path], sweep: Path) -> Path | None:
    for d in (run_dir, *run_dir.parents):
        if d in hydra_dirs:
            return d
        if d == sweep:
            break
    return None


def _derive(job: Job) -> None:
    """Convergence step and loss at convergence: from metrics.json if it has them, else from the loss curve."""
    assert job.metrics is not None
    if "convergence_step" in job.metrics:
        step = job.metrics["convergence_step"]
        job.derived["convergence_step"] = step
        if "loss_at_convergence" in job.metrics or job.losses is None:
            job.derived["loss_at_convergence"] = job.metrics.get("loss_at_convergence")
        else:
            job.derived["loss_at_convergence"] = loss_at_convergence(job.losses, step)
    elif job.losses is not None:
        step = convergence_step(job.losses)
        job.derived["convergence_step"] = step
        job.derived["loss_at_convergence"] = loss_at_convergence(job.losses, step)
    else:
        job.derived["convergence_step"] = job.derived["loss_at_convergence"] = None
    job.derived["learning_steps"] = None if job.losses is None else len(job.losses)
    # Censored at the budget: a run that never completed a greedy loop counts its total steps (a lower bound).
    first = job.metrics.get("first_greedy_loop_learn_step")
    job.derived["learn_steps_to_loop_or_end"] = first if first is not None else job.metrics.get("total_training_steps")


def load_sweep(sweep: Path) -> list[Job]:
    """Every run and every failed job under ``sweep``, in path order."""
    hydra_dirs, run_dirs = _walk(sweep)
    hydra_set = set(hydra_dirs)
    jobs: list[Job] = []
    covered: set[Path] = set()
    for run_dir in run_dirs:
        hdir = _nearest_hydra(run_dir, hydra_set, sweep)
        overrides, config = _read_hydra(hdir) if hdir else ([], {})
        if hdir:
            covered.add(hdir)
        try:
            metrics = json.loads((run_dir / METRICS_FILE).read_text())
            if not isinstance(metrics, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as err:
            jobs.append(_failed(run_dir, overrides, config, f"unreadable {METRICS_FILE} ({err})"))
            continue
        job = Job(
            path=run_dir,
            overrides=overrides,
            variant=metrics.get("variant") or (config.get("variant") or {}).get("name"),
            seed=_int_or_none(metrics.get("seed")),
            metrics=metrics,
            max_env_steps=_int_or_none((config.get("train") or {}).get("max_env_steps")),
        )
        try:
            job.losses = np.load(run_dir / LOSSES_FILE).astype(np.float64)
        except (OSError, ValueError):
            job.reason = f"no readable {LOSSES_FILE}: convergence not computed"
        _derive(job)
        jobs.append(job)
    for hdir in hydra_dirs:
        if hdir not in covered:
            overrides, config = _read_hydra(hdir)
            why = f"no {METRICS_FILE}"
            if (hdir / "checkpoint.pt").exists():
                why += " (a checkpoint.pt: killed or still running)"
            jobs.append(_failed(hdir, overrides, config, why))
    for job in jobs:
        job.group = group_label(job.variant, job.overrides)
    return sorted(jobs, key=lambda j: str(j.path))


def _failed(path: Path, overrides: list[str], config: dict[str, Any], reason: str) -> Job:
    variant = (config.get("variant") or {}).get("name")
    seed = _int_or_none(config.get("seed"))
    return Job(path=path, overrides=overrides, variant=variant, seed=seed, reason=reason)


def ordered_groups(jobs: Sequence[Job]) -> list[str]:
    """Table 2's columns first (dqn, mu05, mu1e6, changeable), then every other group by name."""
    names = {j.group for j in jobs}
    plain = [v for v in VARIANT_ORDER if v in names]
    return plain + sorted(names - set(plain))


# ------------------------------------------------------------------------------------------- statistics


def percentile_ci(samples: np.ndarray, level: float = CI_LEVEL) -> tuple[float, float]:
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


# ------------------------------------------------------------------------------------------ Table 2 rows


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    paper_key: str | None
    fmt: Callable[[float], str]


def _f(digits: int) -> Callable[[float], str]:
    return lambda x: f"{x:.{digits}f}"


def _g(x: float) -> str:
    return f"{x:.3g}"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


TABLE_METRICS = (
    Metric("operation_time_s", "Operation time (s)", "operation_time_s", _f(1)),
    Metric("convergence_step", "Convergence steps", "convergence_step", _f(0)),
    Metric("total_training_steps", "Total training steps", "total_training_steps", _f(0)),
    Metric("loss_at_convergence", "Loss at convergence", "loss", _g),
    Metric("final_loss", "Final loss (last 100 steps)", None, _g),
    Metric("first_greedy_loop_learn_step", "Learning steps to first greedy loop", None, _f(0)),
    Metric("eval_loop_completed", "Greedy loop-completion rate", None, _pct),
)


def group_values(jobs: Sequence[Job], group: str, key: str) -> list[float]:
    """The defined (non-None) values of ``key`` over the finished runs of ``group``."""
    out = []
    for j in jobs:
        if j.finished and j.group == group:
            v = j.value(key)
            if v is not None and not (isinstance(v, float) and not math.isfinite(v)):
                out.append(float(v))
    return out


@dataclass
class Cell:
    mean: float
    ci: tuple[float, float] | None
    n: int
    of: int


def summarise(jobs: Sequence[Job], groups: Sequence[str], resamples: int, seed: int) -> dict[str, dict[str, Cell]]:
    table: dict[str, dict[str, Cell]] = {}
    for m in TABLE_METRICS:
        table[m.key] = {}
        for g in groups:
            vals = group_values(jobs, g, m.key)
            of = sum(1 for j in jobs if j.finished and j.group == g)
            mean, ci = bootstrap_mean(vals, resamples=resamples, seed=seed)
            table[m.key][g] = Cell(mean, ci, len(vals), of)
    return table


def format_cell(cell: Cell, fmt: Callable[[float], str]) -> str:
    if cell.n == 0:
        return f"— (0/{cell.of})"
    ci = f" [{fmt(cell.ci[0])}, {fmt(cell.ci[1])}]" if cell.ci else ""
    return f"{fmt(cell.mean)}{ci} ({cell.n}/{cell.of})"


# ------------------------------------------------------------------------------------------------ claims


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
            v("mu05", "eval_loop_completed"),
            v("dqn", "eval_loop_completed"),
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


# ---------------------------------------------------------------------------------------------- writing


def _atomic_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def runs_csv(jobs: Sequence[Job], sweep: Path) -> str:
    metric_keys = sorted({k for j in jobs if j.metrics for k in j.metrics})
    derived = ["convergence_step", "loss_at_convergence", "learning_steps", "learn_steps_to_loop_or_end"]
    head = ["job", "status", "group", "variant", "seed", "overrides", "max_env_steps", "note", *derived]
    head += [k for k in metric_keys if k not in head]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for j in jobs:
        base: dict[str, Any] = {
            "job": _rel(j.path, sweep),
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


def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root)) or "."
    except ValueError:
        return str(path)


def _paper_cell(group: str, key: str | None) -> str:
    if key is None or group not in PAPER:
        return ""
    value = PAPER[group][key]
    return str(int(value)) if float(value).is_integer() else f"{value:.3f}"


def _fmt_ci(ci: tuple[float, float] | None) -> str:
    return f"[{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "n/a"


def table2_markdown(
    jobs: Sequence[Job], groups: Sequence[str], sweep: Path, resamples: int, seed: int, route: str
) -> str:
    finished = [j for j in jobs if j.finished]
    failed = [j for j in jobs if not j.finished]
    table = summarise(jobs, groups, resamples, seed)
    lines = [
        "# Table 2: ours beside the paper's",
        "",
        f"Sweep `{sweep}`: {len(finished)} runs finished, {len(failed)} failed.",
        f"Cells: mean [95% percentile bootstrap interval, {resamples} resamples, seed {seed}] (runs with a value /"
        " finished runs). Paper rows are Table 2 of Zheng et al. (2022). Operation time: a run's own wall time, or"
        " in a batched job (`train.num_seeds`) the seed's share of the batch's wall time (README, note 12); neither"
        " is comparable with the paper's seconds.",
        "",
        "| | " + " | ".join(groups) + " |",
        "|---|" + "---|" * len(groups),
    ]

    def row(label: str, cells: Sequence[str]) -> None:
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    row("paper column", [PAPER_HEADER.get(g, "(ablation)") for g in groups])
    for m in TABLE_METRICS:
        row(f"{m.label}, ours", [format_cell(table[m.key][g], m.fmt) for g in groups])
        if m.paper_key:
            row(f"{m.label}, paper", [_paper_cell(g, m.paper_key) for g in groups])
    row("Env-step budget", [_budgets(jobs, g) for g in groups])
    row("Stop reasons", [_stop_reasons(jobs, g) for g in groups])
    lines += [
        "",
        "Convergence step: first learning step after which the moving average of the loss over "
        f"{WINDOW} steps stays within max({RTOL:g} × L, {DROP_FRAC:g} × (peak − L)) of its final level L (the "
        f"median of its last {TAIL_FRAC:.0%}); undefined for a curve that never settles or is shorter than "
        f"{3 * WINDOW} steps (`dqn_patrol/convergence.py`). Loss at convergence: mean loss from there to the end. "
        "A run capped by its env-step budget has total training steps at the cap and no first greedy loop.",
        "",
        "## Claims of section 4.3",
        "",
        "Ratios of group means; the interval resamples both groups' runs independently. Verdict: supported when"
        " the interval excludes 1 on the claimed side; not supported when it lies on the other side, or holds 1"
        " but excludes the claimed value; inconclusive otherwise.",
        "",
        "| Claim | Paper | Ours: measured as | Ratio | 95% CI | n | Claimed value in CI | Verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in claims(jobs, resamples, seed):
        inside = "" if c.claimed is None or c.ci is None else ("yes" if c.ci[0] <= c.claimed <= c.ci[1] else "no")
        ratio = f"{c.ratio:.3g}" if math.isfinite(c.ratio) else "n/a"
        lines.append(
            f"| {c.label} | {c.paper} | {c.operationalisation} | {ratio} | {_fmt_ci(c.ci)} | {c.n} | {inside} | "
            f"{c.verdict} |"
        )
    lines += ["", "## Failed jobs", ""]
    if failed:
        lines += ["| Job | Group | Overrides | Why |", "|---|---|---|---|"]
        lines += [f"| `{_rel(j.path, sweep)}` | {j.group} | `{' '.join(j.overrides)}` | {j.reason} |" for j in failed]
    else:
        lines.append("None.")
    notes = [j for j in finished if j.reason]
    if notes:
        lines += ["", "Finished runs with a note:", ""]
        lines += [f"- `{_rel(j.path, sweep)}`: {j.reason}" for j in notes]
    lines += [
        "",
        "## Figures",
        "",
        "- `loss_curves.png`: Figures 7 and 8, loss vs learning step per group (median, interquartile band).",
        "- `metrics.png`: the metrics above with their intervals, the paper's values as red crosses.",
        f"- `route.png`: Figure 9, {route}.",
        "",
    ]
    return "\n".join(lines)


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


# ---------------------------------------------------------------------------------------------- figures


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def _grid(n: int) -> tuple[Any, list[Any]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(n, 2 if n <= 4 else 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 3.4 * rows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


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


def plot_loss_curves(jobs: Sequence[Job], groups: Sequence[str], out: Path) -> None:
    """Figures 7 and 8: per group the median and interquartile band across seeds of the smoothed loss."""
    fig, axes = _grid(len(groups))
    for ax, g in zip(axes, groups, strict=True):
        curves = [j.losses for j in jobs if j.finished and j.group == g and j.losses is not None and len(j.losses)]
        ax.set_title(f"{g} ({len(curves)} runs)", fontsize=10)
        ax.set_xlabel("learning step")
        ax.set_ylabel("loss")
        if not curves:
            continue
        w = max(1, min(WINDOW, *(len(c) for c in curves)))
        smooth = [moving_average(c, w) for c in curves]
        length = max(len(s) for s in smooth)
        mat = np.full((len(smooth), length), np.nan)
        for i, s in enumerate(smooth):
            mat[i, : len(s)] = s
        alive = np.isfinite(mat).sum(axis=0)
        keep = alive >= max(1, math.ceil(len(smooth) / 2))  # steps reached by at least half the runs
        stride = max(1, int(keep.sum()) // 3000)  # a few thousand points draw the same figure
        cols = np.flatnonzero(keep)[::stride]
        x = smoothed_steps(length + w - 1, w)[cols]
        q25, q50, q75 = column_quantiles(mat[:, cols], (0.25, 0.5, 0.75))
        ax.fill_between(x, q25, q75, alpha=0.3, label="interquartile range")
        ax.plot(x, q50, lw=1.2, label=f"median (moving average over {w} steps)")
        conv = group_values(jobs, g, "convergence_step")
        if conv:
            ax.axvline(float(np.median(conv)), color="k", ls="--", lw=1, label="median convergence step")
        if g in PAPER:
            ax.axvline(PAPER[g]["convergence_step"], color="tab:red", ls=":", lw=1, label="paper's convergence step")
        ax.set_ylim(bottom=0)
        if ax is axes[0]:
            ax.legend(fontsize=7)
    fig.suptitle("Training loss vs learning step (cf. Figures 7 and 8)")
    fig.tight_layout()
    _save(fig, out)


def plot_metrics(jobs: Sequence[Job], groups: Sequence[str], out: Path, resamples: int, seed: int) -> None:
    """Table 2's metrics per group: mean and 95% bootstrap interval, the paper's value as a red cross."""
    table = summarise(jobs, groups, resamples, seed)
    fig, axes = _grid(len(TABLE_METRICS))
    x = np.arange(len(groups))
    for ax, m in zip(axes, TABLE_METRICS, strict=True):
        for i, g in enumerate(groups):
            cell = table[m.key][g]
            if cell.n == 0:
                continue
            lo, hi = cell.ci if cell.ci else (cell.mean, cell.mean)
            yerr = [[max(0.0, cell.mean - lo)], [max(0.0, hi - cell.mean)]]
            ax.errorbar([i], [cell.mean], yerr=yerr, fmt="o", color="tab:blue", capsize=4)
            if m.paper_key and g in PAPER:
                ax.plot([i], [PAPER[g][m.paper_key]], "x", color="tab:red", ms=9)
        ax.set_title(m.label, fontsize=10)
        ax.set_xticks(x, groups, rotation=20, ha="right", fontsize=8)
        ax.set_xlim(-0.5, len(groups) - 0.5)
    fig.suptitle("Table 2: ours (mean, 95% bootstrap CI) and the paper's (red x)")
    fig.tight_layout()
    _save(fig, out)


def pick_route_run(jobs: Sequence[Job]) -> Job | None:
    """A changeable run with a checkpoint: of the plain group before ablations, one whose greedy patrol completed
    the loop before one that did not, then the lowest seed."""
    runs = [j for j in jobs if j.finished and j.variant == "changeable" and (j.path / "checkpoint.pt").is_file()]
    runs.sort(
        key=lambda j: (
            j.group != "changeable",
            not j.value("eval_loop_completed"),
            j.seed if j.seed is not None else 1 << 30,
        )
    )
    return runs[0] if runs else None


def draw_route(jobs: Sequence[Job], out: Path, sweep: Path) -> str:
    """Figure 9 via :func:`dqn_patrol.evaluate.evaluate`; returns what was drawn, or why nothing was."""
    from dqn_patrol.checkpoint import CheckpointError
    from dqn_patrol.config import ConfigError
    from dqn_patrol.evaluate import evaluate
    from dqn_patrol.maps import MapError

    run = pick_route_run(jobs)
    if run is None:
        return "not drawn: no finished changeable run with a checkpoint"
    try:
        summary = evaluate(run.path, out=out)
    except (CheckpointError, ConfigError, MapError, OSError) as err:
        return f"not drawn: {' '.join(str(err).split())}"
    except RuntimeError as err:  # torch: a checkpoint of an older network shape than this code builds
        why = " ".join(str(err).split())[:200]
        return f"not drawn: the checkpoint of `{_rel(run.path, sweep)}` does not fit this code ({why})"
    done = "completed the loop" if summary["loop_completed"] else f"stopped ({summary['end']})"
    return f"the greedy patrol of `{_rel(run.path, sweep)}` (seed {run.seed}), which {done}"


# ------------------------------------------------------------------------------------------------- main


def aggregate(sweep: Path, out: Path, resamples: int = RESAMPLES, seed: int = 0) -> list[Job]:
    """Read the sweep and write every output; raises ``FileNotFoundError`` when no job finished."""
    jobs = load_sweep(sweep) if sweep.is_dir() else []
    if not any(j.finished for j in jobs):
        n = len(jobs)
        raise FileNotFoundError(
            f"no finished job under {sweep} ({n} job dir{'s' * (n != 1)} found, none holding {METRICS_FILE})"
        )
    out.mkdir(parents=True, exist_ok=True)
    groups = ordered_groups([j for j in jobs if j.finished]) + sorted(
        {j.group for j in jobs if not j.finished} - {j.group for j in jobs if j.finished}
    )
    _atomic_bytes(out / "runs.csv", runs_csv(jobs, sweep).encode())
    plot_loss_curves(jobs, groups, out / "loss_curves.png")
    plot_metrics(jobs, groups, out / "metrics.png", resamples, seed)
    route = draw_route(jobs, out / "route.png", sweep)
    if route.startswith("not drawn"):
        (out / "route.png").unlink(missing_ok=True)  # never leave an older sweep's route beside this table
    _atomic_bytes(out / "table2.md", table2_markdown(jobs, groups, sweep, resamples, seed, route).encode())
    return jobs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.table2", description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="a multirun sweep dir (searched at any depth)")
    parser.add_argument("--out", type=Path, default=Path("experiments/table2"), help="output dir")
    parser.add_argument("--resamples", type=int, default=RESAMPLES, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    args = parser.parse_args(argv)
    try:
        jobs = aggregate(args.sweep, args.out, args.resamples, args.seed)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    failed = [j for j in jobs if not j.finished]
    for j in failed:
        print(f"failed job: {_rel(j.path, args.sweep)} ({' '.join(j.overrides)}): {j.reason}", file=sys.stderr)
    print(f"{len(jobs) - len(failed)} runs finished, {len(failed)} failed; wrote {args.out / 'table2.md'}")


if __name__ == "__main__":
    main()
