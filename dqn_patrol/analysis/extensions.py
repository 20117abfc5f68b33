"""``python -m dqn_patrol.analysis.extensions SWEEP_DIR --out DIR``: the DQN extensions on the patrol task.

Reads a sweep of ``algo=...`` batched jobs (``make extensions``) and writes, per preset: the greedy loop
completion rate with an exact (Clopper-Pearson) 95% interval, learning steps to the first greedy loop (median
and IQR; a run that never completes is right-censored at its budget, so these quantiles are the Kaplan-Meier
ones, defined only while fewer than that share of runs is censored), the final loss and the seconds per
learning step. Output: ``extensions.md``, ``extensions.csv`` (one row per preset with ``n_seeds``) and
``completion.png`` (the fraction of seeds that completed the loop against learning steps).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dqn_patrol.analysis.figures import save_figure
from dqn_patrol.analysis.rows import read_rows, write_rows
from dqn_patrol.analysis.stats import clopper_pearson, fisher_exact, holm

PRESETS = ("dqn", "double", "dueling", "nstep", "per", "rainbow_lite", "rainbow")
ABLATION = "rainbow_no_"  # conf/ablation/'s labels: rainbow without one part, compared with rainbow


@dataclass
class Run:
    algo: str
    seed: int
    completed: bool  # the greedy policy completed the loop during training
    steps_to_loop: int | None  # learning steps to the first greedy loop (None: censored)
    learn_steps: int  # learning steps trained (the censoring point when never completed)
    final_loss: float | None
    seconds_per_step: float | None


def load_runs(sweep: Path) -> tuple[list[Run], list[str]]:
    """Every seed of every job under ``sweep``, and the jobs (dirs with a .hydra config) that left no results."""
    runs, failed = [], []
    for cfg_file in sorted(sweep.glob("**/.hydra/config.yaml")):
        job = cfg_file.parent.parent
        cfg = yaml.safe_load(cfg_file.read_text())
        k = int(cfg["train"]["num_seeds"])
        dirs = [job] if k == 1 else [job / f"seed{cfg['seed'] + i}" for i in range(k)]
        for d in dirs:
            path = d / "metrics.json"
            if not path.is_file():
                failed.append(f"{cfg['algo']}: {d} (no metrics.json)")
                continue
            m = json.loads(path.read_text())
            first = m["first_greedy_loop_learn_step"]
            steps = m["total_training_steps"]
            runs.append(
                Run(
                    algo=cfg["algo"],
                    seed=m["seed"],
                    completed=first is not None,
                    steps_to_loop=first,
                    learn_steps=steps,
                    final_loss=m["final_loss"],
                    seconds_per_step=m["operation_time_s"] / steps if steps else None,
                )
            )
    return runs, failed


RUN_FIELDS = ("algo", "seed", "completed", "steps_to_loop", "learn_steps", "final_loss", "seconds_per_step")


def write_runs(runs: list[Run], path: Path) -> None:
    """``runs.csv``: one row per run, every value the table is computed from (the committed per-run data)."""
    write_rows(path, RUN_FIELDS, (dataclasses.asdict(r) for r in runs))


def read_runs(path: Path) -> list[Run]:
    """``runs.csv`` back as the runs it was written from."""
    return [Run(**row) for row in read_rows(path)]


def censored_quantile(runs: list[Run], q: float) -> float | None:
    """The q-quantile of learning steps to the first loop, censored runs counted as never (+inf).

    All runs of a preset share one budget, so every censoring time is past every observed time and the
    Kaplan-Meier estimate is the empirical distribution with the censored runs at +inf; the quantile is
    undefined (None) when it falls among them.
    """
    values = sorted(r.steps_to_loop if r.steps_to_loop is not None else math.inf for r in runs)
    x = float(np.quantile(np.array(values), q, method="inverted_cdf"))
    return None if math.isinf(x) else x


def _steps(runs: list[Run]) -> np.ndarray:
    return np.array([r.steps_to_loop if r.steps_to_loop is not None else math.inf for r in runs], dtype=float)


def median_ratio(
    runs: list[Run], base: list[Run], resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """Median steps to the first loop of ``runs`` over ``base``'s, with a 95% percentile-bootstrap interval.

    Censored runs stay at +inf in every resample, so a resample whose median is censored gives a ratio of inf
    (or 0, or nan for inf / inf, counted as no evidence either way: the interval is over the finite ones and inf).
    """
    a, b = _steps(runs), _steps(base)
    rng = np.random.default_rng(seed)
    ra = _median(rng.choice(a, size=(resamples, len(a))))
    rb = _median(rng.choice(b, size=(resamples, len(b))))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = ra / rb
        point = float(_median(a) / _median(b))
    ratios = np.where(np.isnan(ratios), 1.0, ratios)
    low, high = np.quantile(ratios, [0.025, 0.975], method="inverted_cdf")  # no interpolation across inf
    return point, float(low), float(high)


def _median(x: np.ndarray) -> np.ndarray:
    """Row medians as :func:`censored_quantile` takes them (inverted CDF: never an average with an inf)."""
    return np.quantile(x, 0.5, axis=-1, method="inverted_cdf")


def summarise(runs: list[Run]) -> list[dict[str, object]]:
    rows = []
    base = [r for r in runs if r.algo == "dqn"]
    rainbow = [r for r in runs if r.algo == "rainbow"]
    for algo in [a for a in PRESETS if any(r.algo == a for r in runs)] + sorted({r.algo for r in runs} - set(PRESETS)):
        group = [r for r in runs if r.algo == algo]
        n, k = len(group), sum(r.completed for r in group)
        low, high = clopper_pearson(k, n)
        losses = [r.final_loss for r in group if r.final_loss is not None]
        sps = [r.seconds_per_step for r in group if r.seconds_per_step is not None]
        ratio, ratio_low, ratio_high = median_ratio(group, base) if base else (math.nan,) * 3
        ablated = algo.startswith(ABLATION) and rainbow
        vs_rainbow = median_ratio(group, rainbow) if ablated else (math.nan,) * 3
        rows.append(
            {
                "algo": algo,
                "n_seeds": n,
                "completed": k,
                "completion_rate": k / n,
                "completion_ci_low": low,
                "completion_ci_high": high,
                "steps_to_loop_q25": censored_quantile(group, 0.25),
                "steps_to_loop_median": censored_quantile(group, 0.5),
                "steps_to_loop_q75": censored_quantile(group, 0.75),
                "median_ratio_vs_dqn": ratio,
                "median_ratio_ci_low": ratio_low,
                "median_ratio_ci_high": ratio_high,
                "ratio_vs_rainbow": vs_rainbow[0],
                "ratio_vs_rainbow_ci_low": vs_rainbow[1],
                "ratio_vs_rainbow_ci_high": vs_rainbow[2],
                "censored": n - k,
                "budget_learn_steps": max(r.learn_steps for r in group if not r.completed) if k < n else None,
                "final_loss_mean": float(np.mean(losses)) if losses else None,
                "ms_per_learning_step": 1000 * float(np.median(sps)) if sps else None,
            }
        )
    return rows


def _fmt(x: object, digits: int = 0) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:,.{digits}f}"
    return str(x)


def _ratio(r: dict[str, object], key: str = "median_ratio_vs_dqn", prefix: str = "median_ratio") -> str:
    point, low, high = (float(r[k]) for k in (key, f"{prefix}_ci_low", f"{prefix}_ci_high"))  # type: ignore[arg-type]
    return "—" if math.isnan(point) else f"{point:.2f} [{low:.2f}, {high:.2f}]"


def ablation_findings(rows: list[dict[str, object]]) -> list[str]:
    """One line per ablation: whether removing the part changed rainbow, on either measure. Completion: Fisher's
    exact test of the ablation's rate against rainbow's, Holm-adjusted over the ablations (alpha 0.05). Speed: the
    95% interval of the median-steps ratio excludes 1. A part matters here when its removal makes rainbow worse on
    either, hurts when it makes it better, and no effect is detected otherwise."""
    base = next((r for r in rows if r["algo"] == "rainbow"), None)
    ablations = [r for r in rows if str(r["algo"]).startswith(ABLATION)]
    if base is None or not ablations:
        return []
    k0, n0 = int(base["completed"]), int(base["n_seeds"])  # type: ignore[call-overload]
    ps = holm([fisher_exact(int(r["completed"]), int(r["n_seeds"]), k0, n0) for r in ablations])  # type: ignore[call-overload]
    out = []
    for r, p in zip(ablations, ps, strict=True):
        low, high = float(r["ratio_vs_rainbow_ci_low"]), float(r["ratio_vs_rainbow_ci_high"])  # type: ignore[arg-type]
        rate = float(r["completion_rate"])  # type: ignore[arg-type]
        worse = (p < 0.05 and rate < k0 / n0) or low > 1
        better = (p < 0.05 and rate > k0 / n0) or high < 1
        verdicts = {
            (True, False): "matters: rainbow without it is worse",
            (False, True): "hurts here: rainbow without it is better",
            (True, True): "conflicting measures",
            (False, False): "no effect detected",
        }
        verdict = verdicts[worse, better]
        part = str(r["algo"])[len(ABLATION) :]
        ratio = _ratio(r, "ratio_vs_rainbow", "ratio_vs_rainbow")
        out.append(
            f"- **{part}** {verdict}: {r['completed']}/{r['n_seeds']} completed against rainbow's {k0}/{n0} "
            f"(Fisher, Holm-adjusted p = {p:.3g}); median steps to the loop over rainbow's {ratio}."
        )
    return out


def write_markdown(rows: list[dict[str, object]], failed: list[str], out: Path, command: str) -> None:
    lines = [
        "# DQN extensions on the patrol task (ring30, mu = 0)",
        "",
        f"Written by `{command}`. Each preset trains its seeds in one batched job (`train.num_seeds`); a run stops",
        "when its greedy policy first completes the loop, or at the env-step budget (then it is censored: it",
        "counts as never completing, it is not dropped). Interval: exact Clopper-Pearson 95%. Steps to the first",
        "loop: learning steps, quantiles over all seeds with censored runs at infinity (— where a quantile falls",
        "among them). ms per learning step: the seed's charged share of the batch's wall time per learning step",
        "(the whole loop, not the learning step alone; `make bench` times the step itself). Ratio: the preset's",
        "median steps to the first loop over dqn's, with a 95% percentile-bootstrap interval (10,000 resamples",
        "of each preset's seeds, censored runs kept at infinity); below 1 = faster than dqn. Final loss: the mean of",
        "each run's last 100 learning steps of its own loss (Huber for rainbow_lite, C51's cross-entropy for rainbow",
        "and its ablations that keep C51, importance-weighted with prioritized replay, n-step targets with n-step",
        "returns): not comparable between presets, only within one. rainbow_no_X: rainbow without part X",
        "(conf/ablation/, as Hessel et al.'s ablation); its ratio to rainbow is taken the same way.",
        "",
        "| preset | seeds | greedy loop completed | 95% CI | steps to loop: median | IQR | ratio to dqn [95% CI] "
        "| ratio to rainbow | final loss | ms / learning step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        iqr = f"{_fmt(r['steps_to_loop_q25'])}–{_fmt(r['steps_to_loop_q75'])}"
        rate = f"{r['completed']}/{r['n_seeds']} ({100 * float(r['completion_rate']):.0f}%)"  # type: ignore[arg-type]
        ci = f"[{100 * float(r['completion_ci_low']):.1f}%, {100 * float(r['completion_ci_high']):.1f}%]"  # type: ignore[arg-type]
        lines.append(
            f"| {r['algo']} | {r['n_seeds']} | {rate} | {ci} | {_fmt(r['steps_to_loop_median'])} | {iqr} "
            f"| {_ratio(r)} | {_ratio(r, 'ratio_vs_rainbow', 'ratio_vs_rainbow')} | {_fmt(r['final_loss_mean'], 4)} "
            f"| {_fmt(r['ms_per_learning_step'], 3)} |"
        )
    findings = ablation_findings(rows)
    if findings:
        lines += [
            "",
            "Rainbow's parts on this task (rainbow without each, against rainbow; each ratio's interval is 95% on its "
            "own, not adjusted for the six):",
            "",
        ]
        lines += findings
    if failed:
        lines += ["", "Runs without results (not in the table):", "", *[f"- {f}" for f in failed]]
    out.write_text("\n".join(lines) + "\n")


def write_csv(rows: list[dict[str, object]], out: Path) -> None:
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot(runs: list[Run], out: Path) -> None:
    """The fraction of seeds that completed the loop against learning steps: the presets on the left, rainbow and
    its ablations (where the sweep has them) on the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = list(dict.fromkeys(r.algo for r in runs))
    panels = [[a for a in algos if not a.startswith(ABLATION)]]
    if any(a.startswith(ABLATION) for a in algos):
        panels.append([a for a in algos if a == "rainbow" or a.startswith(ABLATION)])
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4), squeeze=False)
    for ax, panel, title in zip(axes[0], panels, ("presets", "rainbow and its ablation"), strict=False):
        for algo in panel:
            group = [r for r in runs if r.algo == algo]
            steps = sorted(r.steps_to_loop for r in group if r.steps_to_loop is not None)
            xs = [0, *steps, max(r.learn_steps for r in group)]
            ys = [0, *[(i + 1) / len(group) for i in range(len(steps))], len(steps) / len(group)]
            ax.step(xs, ys, where="post", label=f"{algo} ({len(group)} seeds)")
        ax.set_title(title if len(panels) > 1 else "")
        ax.set_xlabel("learning steps")
        ax.set_ylabel("fraction of seeds: greedy loop completed")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dqn_patrol.analysis.extensions", description=__doc__.splitlines()[0]
    )
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--out", type=Path, default=Path("experiments/extensions"))
    args = parser.parse_args(argv)
    if not args.sweep.is_dir():
        print(f"error: {args.sweep}: no such sweep directory", file=sys.stderr)
        sys.exit(2)
    runs, failed = load_runs(args.sweep)
    if not runs:
        print(f"error: {args.sweep}: no finished runs found", file=sys.stderr)
        sys.exit(2)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = summarise(runs)
    write_markdown(rows, failed, args.out / "extensions.md", "make extensions")
    write_csv(rows, args.out / "extensions.csv")
    write_runs(runs, args.out / "runs.csv")
    plot(runs, args.out / "completion.png")
    print(
        f"wrote {args.out}/extensions.md, extensions.csv, runs.csv, completion.png ({len(runs)} runs)", file=sys.stderr
    )


if __name__ == "__main__":
    main()
