"""The matplotlib figures: ``loss_curves.png`` (Figures 7 and 8) and ``metrics.png`` (Table 2's metrics)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.analysis.jobs import Job, group_values
from dqn_patrol.analysis.paper import PAPER
from dqn_patrol.analysis.stats import column_quantiles
from dqn_patrol.analysis.table import TABLE_METRICS, summarise
from dqn_patrol.convergence import WINDOW, moving_average, smoothed_steps


def save_figure(fig: Any, path: Path, dpi: int = 100) -> None:
    """Write ``fig`` to ``path`` as a PNG whole or not at all (a temporary file, then a rename), and close it."""
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def axes_grid(n: int) -> tuple[Any, list[Any]]:
    # matplotlib only once a figure is drawn, its headless backend chosen before pyplot loads (no display needed).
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


def loss_band(curves: Sequence[np.ndarray]) -> tuple[int, np.ndarray, list[np.ndarray]]:
    """(window, learning steps, [q25, median, q75]) of the moving-averaged ``curves`` across runs, over the steps
    that at least half the runs reach."""
    w = max(1, min(WINDOW, *(len(c) for c in curves)))
    smooth = [moving_average(c, w) for c in curves]
    length = max(len(s) for s in smooth)
    mat = np.full((len(smooth), length), np.nan)
    for i, s in enumerate(smooth):
        mat[i, : len(s)] = s
    alive = np.isfinite(mat).sum(axis=0)
    keep = alive >= max(1, math.ceil(len(smooth) / 2))
    stride = max(1, int(keep.sum()) // 3000)  # a few thousand points draw the same figure
    cols = np.flatnonzero(keep)[::stride]
    x = smoothed_steps(length + w - 1, w)[cols]
    return w, x, column_quantiles(mat[:, cols], (0.25, 0.5, 0.75))


def plot_loss_curves(jobs: Sequence[Job], groups: Sequence[str], out: Path) -> None:
    """Figures 7 and 8: per group the median and interquartile band across seeds of the smoothed loss."""
    fig, axes = axes_grid(len(groups))
    for ax, g in zip(axes, groups, strict=True):
        curves = [j.losses for j in jobs if j.finished and j.group == g and j.losses is not None and len(j.losses)]
        ax.set_title(f"{g} ({len(curves)} runs)", fontsize=10)
        ax.set_xlabel("learning step")
        ax.set_ylabel("loss")
        if not curves:
            continue
        w, x, (q25, q50, q75) = loss_band(curves)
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
    save_figure(fig, out)


def plot_metrics(jobs: Sequence[Job], groups: Sequence[str], out: Path, resamples: int, seed: int) -> None:
    """Table 2's metrics per group: mean and 95% bootstrap interval, the paper's value as a red cross."""
    table = summarise(jobs, groups, resamples, seed)
    fig, axes = axes_grid(len(TABLE_METRICS))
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
    save_figure(fig, out)
