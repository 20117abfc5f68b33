"""``python -m experiments.study`` (``make study``): why a large mu fails, and what the paper's Table 2 measured.

Six parts, each a grid of cells; every cell trains ``--seeds`` seeds (0..S-1 in every cell: common seeds) in one
batched job, so seed s of two cells differs only by the factors that differ:

- A, the loitering boundary. From a safe cell, staying on safe cells forever is worth mu / (1 - gamma) under
  eq. (7); reaching a target k steps away is worth mu (1 - gamma^(k-1)) / (1 - gamma) + gamma^(k-1). Loitering is
  optimal whenever mu > 1 - gamma, whatever k: the prediction is a threshold at mu / (1 - gamma) = 1.
- B, tutorial fidelity: terminal masking x mu x network (the tutorial's 10 units, N(0, 0.3)) x RMSProp's start,
  run to a fixed horizon; which of these gives the paper's loss ratio of mu = 0.5 to mu = 0.
- C, potential-based shaping (Ng et al. 1999) at mu = 0.05 and 0.5: the optimal policy should be mu = 0's.
- D, changeable mu: mu = 0.05 switched to 0 at several learning steps, and the A/A control (mu1e6 against
  changeable, identical up to the switch).
- E, generality: ring30 and corridor30 (3 map seeds) x segments x mu.
- F, the refined threshold mu = (1 - gamma) gamma^(k-1) of part A, tested on mu values it was not derived from,
  on both sides of it at each gamma; the prediction was committed before these cells ran.

Cells run two at a time (one per core) into ``multirun/study/seeds<S>/<cell>``; a finished cell is reported, not
trained again, so an interrupted study continues where it stopped. The report (``study.md``, ``cells.csv``,
figures) goes to ``experiments/study/`` from the full study (20 seeds), else beside its sweep.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.analysis.figures import save_figure

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "study"
SWEEP = ROOT / "multirun" / "study"
SEEDS = 20  # per cell, in the full study
BUDGET = 30000  # env steps per run (5,960 learning steps)
HORIZON = 5000  # learning steps of part B's loss AUC (every run of part B reaches it: stop_on_loop=false)
PAPER_LOSS_RATIO = 0.040 / 0.030  # Table 2: loss at convergence, mu = 0.5 over mu = 0
# Part F's grid, on both sides of the refined thresholds 0.059 (gamma = 0.9) and 0.039 (gamma = 0.95), none of
# them a value of part A's grid, chosen and committed (with the prediction) before any of them ran.
F_GRID = ((0.9, (0.055, 0.065, 0.07)), (0.95, (0.03, 0.035, 0.045)))
PARTS = "ABCDEF"


MARGIN = 0.25  # TOST's equivalence margin on a completion difference, for every "no difference" the report says

# Every p value the report prints, in order: (what it tests, p). The report ends with all of them Holm-adjusted as
# one family, the study's 72 cells being one study (Holm 1979).
Tests = list[tuple[str, float]]
TOST = "equivalence (TOST): "  # the label that puts a test in the equivalence family


def equivalence(k1: int, n1: int, k2: int, n2: int, what: str, tests: Tests) -> str:
    """TOST on a completion difference at MARGIN: the words a "no difference" needs (or says it lacks); its p joins
    the study's equivalence family (``what`` names it)."""
    from dqn_patrol.analysis.stats import tost_proportions

    eq = tost_proportions(k1, n1, k2, n2, MARGIN)
    p = max(eq.p_low, eq.p_high)
    tests.append((f"{TOST}{what}", p))
    verdict = "equivalent" if eq.equivalent else "not shown equivalent"
    return f"{verdict} within +-{MARGIN:g} (TOST p = {p:.2g}, 90% CI [{eq.interval[0]:+.2f}, {eq.interval[1]:+.2f}])"


def loiter_threshold(gamma: float, k: float) -> float:
    """Part A's refined threshold (1 - gamma) gamma^(k-1), k the steps to a target along cells that pay no bonus.

    Kept for the report of the prediction that part F tested (and refuted). It never described the optimum: the
    exact solver (``python -m dqn_patrol.optimum``) finds the optimal policy stops reaching targets at mu = 1 - gamma,
    since the optimal path runs along the safe middle lane and steps onto the target from it.
    """
    return (1.0 - gamma) * gamma ** (k - 1.0)


@dataclass(frozen=True)
class Cell:
    """A cell: its part, its name, its factors (named like their config keys) and the overrides that set them."""

    part: str
    name: str
    factors: dict[str, Any] = field(hash=False)
    overrides: tuple[str, ...]


def _cell(part: str, factors: dict[str, Any], overrides: list[str]) -> Cell:
    name = part + "_" + "_".join(f"{k.split('.')[-1]}{_short(v)}" for k, v in factors.items())
    return Cell(part, name, factors, tuple(overrides))


def _short(v: Any) -> str:
    return "-".join(map(str, v)) if isinstance(v, list) else f"{v:g}" if isinstance(v, float) else str(v)


def cells(budget: int = BUDGET) -> list[Cell]:
    """Every cell of the study, each run to at most ``budget`` env steps."""
    base = ["variant=dqn", f"train.max_env_steps={budget}"]
    out = []
    for gamma in (0.9, 0.95):  # A
        for mu in (0.0, 0.02, 0.05, 0.08, 0.1, 0.12, 0.2, 0.5):
            out.append(_cell("A", {"mu": mu, "gamma": gamma}, [*base, f"mu={mu}", f"agent.gamma={gamma}"]))
    for gamma, mus in F_GRID:  # F: after A, on fresh values
        for mu in mus:
            out.append(_cell("F", {"mu": mu, "gamma": gamma}, [*base, f"mu={mu}", f"agent.gamma={gamma}"]))
    for mask in (True, False):  # B: to a fixed horizon
        for mu in (0.0, 0.5):
            for hidden, init in (([64, 64], "torch"), ([10], "tutorial")):  # ours; the tutorial's network
                for v0 in (0.0, 1.0):
                    over = [*base, "train.stop_on_loop=false", f"mu={mu}", f"agent.mask_terminal={str(mask).lower()}"]
                    over += [f"agent.hidden=[{','.join(map(str, hidden))}]", f"agent.init={init}"]
                    over += [f"agent.rmsprop_init={v0}"]
                    factors = {"mask_terminal": mask, "mu": mu, "hidden": hidden, "init": init, "rmsprop_init": v0}
                    out.append(_cell("B", factors, over))
    for mu in (0.05, 0.5):  # C
        for shaping in ("potential", "progress"):
            out.append(_cell("C", {"mu": mu, "shaping": shaping}, [*base, f"mu={mu}", f"reward.shaping={shaping}"]))
    for switch in (250, 500, 1000, 2000):  # D
        over = [*base[1:], "variant=changeable", "variant.mu=0.05", f"variant.mu_switch_step={switch}"]
        out.append(_cell("D", {"mu": 0.05, "mu_switch_step": switch}, over))
    for variant in ("mu1e6", "changeable"):
        out.append(_cell("D", {"variant": variant}, [*base[1:], f"variant={variant}"]))
    for env_map, map_seed in (("ring30", 0), ("corridor30", 0), ("corridor30", 1), ("corridor30", 2)):  # E
        for segments in (8, 16, 32):
            for mu in (0.0, 0.05):
                factors = {"map": env_map, "map_seed": map_seed, "segments": segments, "mu": mu}
                over = [*base, f"env.map={env_map}", f"env.map_seed={map_seed}", f"env.segments={segments}", f"mu={mu}"]
                out.append(_cell("E", factors, over))
    return out


def finished(run_dir: Path, seeds: int) -> bool:
    """Whether every seed of a batched job has written its metrics (the last file a finished run writes)."""
    return all((run_dir / (f"seed{s}" if seeds > 1 else "") / "metrics.json").is_file() for s in range(seeds))


def run_cell(cell: Cell, seeds: int, sweep: Path) -> tuple[str, float]:
    """Train (or report) one cell's seeds in one batched job; its name and wall seconds."""
    import dqn_patrol

    t0 = time.perf_counter()
    dqn_patrol.train([*cell.overrides, "seed=0", f"train.num_seeds={seeds}"], run_dir=sweep / cell.name)
    return cell.name, time.perf_counter() - t0


def run(todo: list[Cell], seeds: int, sweep: Path, jobs: int) -> None:
    start = time.perf_counter()
    print(f"study: {len(todo)} cells x {seeds} seeds into {sweep}, {jobs} at a time", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_cell, cell, seeds, sweep) for cell in todo]
        for done, future in enumerate(as_completed(futures), 1):
            name, seconds = future.result()
            elapsed = time.perf_counter() - start
            print(
                f"  [{done}/{len(todo)}] {name}: {seconds:.0f} s (study {elapsed:.0f} s)", file=sys.stderr, flush=True
            )


# ---------------------------------------------------------------------------------------------- statistics


def interval(arms: list[np.ndarray], statistic: Callable[..., float]) -> tuple[float, float]:
    """The stratified-bootstrap 95% interval of ``statistic`` (10,000 resamples; nan where it has none)."""
    from dqn_patrol.analysis.stats import stratified_bootstrap_ci

    _, ci = stratified_bootstrap_ci(arms, statistic)
    return ci if ci is not None else (float("nan"), float("nan"))


def steps_to_loop(runs: list[dict[str, Any]], budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Learning steps to the first greedy loop, censored runs at the budget, and whether each was observed."""
    observed = np.array([r["first_greedy_loop_learn_step"] is not None for r in runs])
    times = np.array([r["first_greedy_loop_learn_step"] or budget for r in runs], dtype=float)
    return times, observed


# ------------------------------------------------------------------------------------------------- reading


def read_cell(cell: Cell, seeds: int, sweep: Path, horizon: int) -> list[dict[str, Any]]:
    runs = []
    for s in range(seeds):
        d = sweep / cell.name / (f"seed{s}" if seeds > 1 else "")
        m = json.loads((d / "metrics.json").read_text())
        losses = np.load(d / "losses.npy")
        m["loss_auc"] = float(losses[:horizon].mean()) if len(losses) >= horizon else None
        runs.append(m)
    return runs


def summarise(cell: Cell, runs: list[dict[str, Any]], budget: int) -> dict[str, Any]:
    from dqn_patrol.analysis.censored import censored_iqm
    from dqn_patrol.analysis.stats import clopper_pearson, iqm

    n = len(runs)
    times, observed = steps_to_loop(runs, budget)
    completed = int(observed.sum())
    low, high = clopper_pearson(completed, n)
    iqm_low, iqm_high = interval([times], iqm)
    aucs = [r["loss_auc"] for r in runs if r["loss_auc"] is not None]
    return {
        "part": cell.part,
        "cell": cell.name,
        **cell.factors,
        "n_seeds": n,
        "completed": completed,
        "completion_rate": round(completed / n, 4),
        "completion_low": round(low, 4),
        "completion_high": round(high, 4),
        "iqm_steps_to_first_loop": round(iqm(times), 1),
        "iqm_is_lower_bound": censored_iqm(times, observed).n_censored_inside > 0,
        "iqm_low": round(iqm_low, 1),
        "iqm_high": round(iqm_high, 1),
        "censored": n - completed,
        "loss_auc": round(float(np.mean(aucs)), 6) if len(aucs) == n else None,
        "final_loss": round(float(np.mean([r["final_loss"] for r in runs])), 6),
    }


# -------------------------------------------------------------------------------------------------- report


def _pct(lo: float, hi: float) -> str:
    return f"[{100 * lo:.0f}%, {100 * hi:.0f}%]"


def _row(r: dict[str, Any]) -> str:
    bound = " (lower bound)" if r["iqm_is_lower_bound"] else ""
    return (
        f"{r['completed']}/{r['n_seeds']} | {_pct(r['completion_low'], r['completion_high'])} | "
        f"{r['iqm_steps_to_first_loop']:,.0f} [{r['iqm_low']:,.0f}, {r['iqm_high']:,.0f}]{bound}"
    )


def route_steps() -> list[int]:
    """ring30's steps from one target to the next along the route (its 16 segments)."""
    from dqn_patrol.env import PatrolRingEnv

    env = PatrolRingEnv()
    return np.diff([0, *env.route.targets]).tolist()


def part_a(rows: list[dict[str, Any]], out: Path, tests: Tests) -> list[str]:
    from dqn_patrol.analysis.stats import clopper_pearson, fisher_exact

    a = [r for r in rows if r["part"] == "A"]
    steps = route_steps()
    k = float(np.median(steps))
    lines = [
        "## A. The loitering boundary",
        "",
        "Prediction 1 (every cell safe): loitering on safe cells is optimal when mu / (1 - gamma) > 1, whatever "
        "the distance to the target. Prediction 2 (ring30 as it is): the route hugs the core, so the cells "
        "before a target pay no bonus; from a safe cell, heading for a target k steps away is then worth about "
        f"gamma^(k-1) against mu / (1 - gamma) for loitering, and loitering wins when mu > (1 - gamma) "
        f"gamma^(k-1). On ring30 the targets are {min(steps)}-{max(steps)} steps apart (median {k:g}), which puts "
        f"the threshold at mu = {loiter_threshold(0.9, k):.3f} for gamma = 0.9 and "
        f"{loiter_threshold(0.95, k):.3f} for gamma = 0.95.",
        "",
        "| gamma | mu | mu / (1 - gamma) | loitering predicted (1 / 2) | completed | 95% CI | "
        "IQM learning steps to first loop [95% CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in a:
        ratio = r["mu"] / (1 - r["gamma"])
        one = "yes" if ratio > 1 + 1e-9 else "no"
        two = "yes" if r["mu"] > loiter_threshold(r["gamma"], k) else "no"
        lines.append(f"| {r['gamma']:g} | {r['mu']:g} | {ratio:.2f} | {one} / {two} | {_row(r)} |")

    def done(rs: list[dict[str, Any]]) -> int:
        return sum(r["completed"] for r in rs)

    def total(rs: list[dict[str, Any]]) -> int:
        return sum(r["n_seeds"] for r in rs)

    lines.append("")
    for label, loiters in (
        ("prediction 1", lambda r: r["mu"] / (1 - r["gamma"]) > 1 + 1e-9),
        ("prediction 2", lambda r: r["mu"] > loiter_threshold(r["gamma"], k)),
    ):
        below = [r for r in a if not loiters(r) and r["mu"] > 0]  # mu = 0 has no bonus to loiter for
        above = [r for r in a if loiters(r)]
        if below and above:
            lo_b, hi_b = clopper_pearson(done(below), total(below))
            lo_a, hi_a = clopper_pearson(done(above), total(above))
            p = fisher_exact(done(below), total(below), done(above), total(above))
            tests.append((f"A, {label}: completion where loitering should not pay against where it should", p))
            lines.append(
                f"- By {label}: where loitering should not pay (mu > 0, {len(below)} cells) "
                f"{done(below)}/{total(below)} runs completed the loop {_pct(lo_b, hi_b)}; where it should "
                f"({len(above)} cells) {done(above)}/{total(above)} {_pct(lo_a, hi_a)} (Fisher's exact test "
                f"p = {p:.2g})."
            )
    plot_boundary(a, out / "boundary.png", k)
    return [*lines, "", "![completion against mu / (1 - gamma)](boundary.png)", ""]


def part_f(rows: list[dict[str, Any]], tests: Tests) -> list[str]:
    from dqn_patrol.analysis.stats import clopper_pearson, fisher_exact

    f = [r for r in rows if r["part"] == "F"]
    k = float(np.median(route_steps()))
    lines = [
        "## F. The refined threshold on fresh values",
        "",
        "Part A's second threshold was derived after its first cells had come in. These mu values are not on "
        "part A's grid; the prediction was committed before any of them ran: a cell below the threshold completes "
        "the loop in some of its runs, and a cell above it in none.",
        "",
        "| gamma | mu | threshold | predicted | completed | 95% CI | IQM learning steps to first loop [95% CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in f:
        mu_star = loiter_threshold(r["gamma"], k)
        side = "loiters: 0 runs" if r["mu"] > mu_star else "completes: > 0 runs"
        lines.append(f"| {r['gamma']:g} | {r['mu']:g} | {mu_star:.3f} | {side} | {_row(r)} |")
    below = [r for r in f if r["mu"] <= loiter_threshold(r["gamma"], k)]
    above = [r for r in f if r["mu"] > loiter_threshold(r["gamma"], k)]
    if below and above:
        kb, nb = sum(r["completed"] for r in below), sum(r["n_seeds"] for r in below)
        ka, na = sum(r["completed"] for r in above), sum(r["n_seeds"] for r in above)
        held = all(r["completed"] == 0 for r in above) and all(r["completed"] > 0 for r in below)
        p = fisher_exact(kb, nb, ka, na)
        tests.append(("F: completion below the refined threshold against above it", p))
        eq = equivalence(kb, nb, ka, na, "F, below against above", tests)
        lines += [
            "",
            f"- Below: {kb}/{nb} runs completed {_pct(*clopper_pearson(kb, nb))}; above: {ka}/{na} "
            f"{_pct(*clopper_pearson(ka, na))} (Fisher's exact test p = {p:.2g}; {eq}). "
            + ("Every cell went as predicted." if held else "Not every cell went as predicted: see the table."),
        ]
    bands: dict[str, list[int]] = {}
    for r in (r for r in rows if r["part"] in "AF" and r["mu"] > 0):
        if r["mu"] <= loiter_threshold(r["gamma"], k):
            band = "at or below (1 - gamma) gamma^(k-1)"
        elif r["mu"] < 1 - r["gamma"] - 1e-12:
            band = "between (1 - gamma) gamma^(k-1) and 1 - gamma"
        else:
            band = "at or above 1 - gamma"
        got = bands.setdefault(band, [0, 0, 0])
        got[0], got[1], got[2] = got[0] + r["completed"], got[1] + r["n_seeds"], got[2] + 1
    if bands:
        lines += [
            "- Parts A and F together (mu > 0), by where mu lies: "
            + "; ".join(
                f"{band}: {kc}/{nc} runs completed {_pct(*clopper_pearson(kc, nc))} ({cells} cells)"
                for band, (kc, nc, cells) in bands.items()
            )
            + ".",
        ]
    return [*lines, ""]


def part_a_survival(
    rows: list[dict[str, Any]], runs: dict[str, list[dict[str, Any]]], budget: int, out: Path
) -> list[str]:
    cells = [r for r in rows if r["part"] == "A" and r["gamma"] == 0.9]
    curves = [(f"mu = {r['mu']:g}", *steps_to_loop(runs[r["cell"]], budget)) for r in cells]
    plot_survival(curves, out / "boundary_km.png", budget, "Kaplan-Meier, gamma = 0.9")
    return ["![Kaplan-Meier curves at gamma = 0.9](boundary_km.png)", ""]


def plot_boundary(rows: list[dict[str, Any]], path: Path, k: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for gamma, marker in ((0.9, "o"), (0.95, "s")):
        pts = sorted((r for r in rows if r["gamma"] == gamma), key=lambda r: r["mu"])
        x = np.array([r["mu"] / (1 - gamma) for r in pts])
        y = np.array([r["completion_rate"] for r in pts])
        err = np.array(
            [
                [r["completion_rate"] - r["completion_low"] for r in pts],
                [r["completion_high"] - r["completion_rate"] for r in pts],
            ]
        )
        ax.errorbar(x, y, yerr=err, marker=marker, capsize=3, label=f"gamma = {gamma:g}")
    ax.axvline(1.0, color="tab:red", ls="--", label="prediction 1: mu = 1 - gamma")
    for gamma, style in ((0.9, ":"), (0.95, "-.")):
        mu_star = loiter_threshold(gamma, k)
        ax.axvline(
            mu_star / (1 - gamma),
            color="tab:purple",
            ls=style,
            label=f"prediction 2, gamma = {gamma:g}: mu = {mu_star:.3f}",
        )
    ax.set_xscale("symlog", linthresh=0.2)
    ax.set_xlabel("mu / (1 - gamma)")
    ax.set_ylabel("share of seeds completing the loop")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title("The loitering boundary (95% exact intervals)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def part_b(rows: list[dict[str, Any]], runs: dict[str, list[dict[str, Any]]], horizon: int, out: Path) -> list[str]:
    b = [r for r in rows if r["part"] == "B"]
    lines = [
        "## B. Tutorial fidelity: which choice gives the paper's loss ratio",
        "",
        f"Every run to the same horizon; loss AUC = the mean loss over learning steps 1..{horizon:,} (the "
        "tutorial's logged cost is this divided by the number of actions: the ratio is the same). Ratio: mu = 0.5 "
        "over mu = 0, seed s against seed s (paired bootstrap, 95%). The paper's Table 2 gives "
        f"{PAPER_LOSS_RATIO:.2f} (0.040 / 0.030); its text says about 0.75.",
        "",
        "| mask_terminal | hidden | init | rmsprop_init | loss AUC, mu = 0 | loss AUC, mu = 0.5 | ratio [95% CI] | "
        "completed, mu = 0 / 0.5 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    bars: list[tuple[str, float, float, float]] = []
    for r0 in (r for r in b if r["mu"] == 0.0):
        key = tuple(_short(r0[k]) for k in ("mask_terminal", "hidden", "init", "rmsprop_init"))
        r5 = next(
            r
            for r in b
            if r["mu"] == 0.5
            and tuple(_short(r[k]) for k in ("mask_terminal", "hidden", "init", "rmsprop_init")) == key
        )
        x = np.array([m["loss_auc"] for m in runs[r0["cell"]]], dtype=float)
        y = np.array([m["loss_auc"] for m in runs[r5["cell"]]], dtype=float)
        ratio = float(y.mean() / x.mean())
        lo, hi = interval([np.stack([x, y], axis=1)], lambda xy: float(xy[:, 1].mean() / xy[:, 0].mean()))  # paired
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]} | {key[3]} | {x.mean():.4f} | {y.mean():.4f} | "
            f"{ratio:.2f} [{lo:.2f}, {hi:.2f}] | "
            f"{r0['completed']}/{r0['n_seeds']} / {r5['completed']}/{r5['n_seeds']} |"
        )
        bars.append((f"mask={key[0]}, {key[1]} ({key[2]}), v0={key[3]}", ratio, lo, hi))
    plot_ratios(bars, out / "fidelity.png")
    return [*lines, "", "![loss ratio of each tutorial-fidelity setting](fidelity.png)", ""]


def plot_ratios(bars: list[tuple[str, float, float, float]], path: Path) -> None:
    """Part B: each setting's loss AUC ratio, mu = 0.5 over mu = 0, with its interval, beside the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    y = np.arange(len(bars))
    ratio = np.array([b[1] for b in bars])
    err = np.array([[b[1] - b[2] for b in bars], [b[3] - b[1] for b in bars]])
    ax.errorbar(ratio, y, xerr=err, fmt="o", capsize=3)
    ax.axvline(PAPER_LOSS_RATIO, color="tab:red", ls="--", label=f"paper's Table 2: {PAPER_LOSS_RATIO:.2f}")
    ax.set_yticks(y, [b[0] for b in bars], fontsize=7)
    ax.set_xlabel("loss AUC ratio, mu = 0.5 over mu = 0 (95% paired interval)")
    ax.set_title("Tutorial fidelity: which setting gives the paper's loss ratio")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_survival(curves: list[tuple[str, np.ndarray, np.ndarray]], path: Path, budget: int, title: str) -> None:
    """Kaplan-Meier curves: the share of seeds that have not yet completed a greedy loop, against learning steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dqn_patrol.analysis.censored import kaplan_meier

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, times, observed in curves:
        t, surv = kaplan_meier(times, observed)
        ax.step(np.r_[0, t, budget], np.r_[1.0, surv, surv[-1] if len(surv) else 1.0], where="post", label=label)
    ax.set_xlabel("learning steps")
    ax.set_ylabel("seeds without a completed greedy loop")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


SHAPING_SIGNAL = {
    "potential": "eq. (7)'s bonus as a potential (the map's bonus cells)",
    "progress": "the exact walking distance to the target (a privileged signal: the agent's view does not hold it)",
}


def part_c(
    rows: list[dict[str, Any]], runs: dict[str, list[dict[str, Any]]], budget: int, out: Path, tests: Tests
) -> list[str]:
    from dqn_patrol.analysis.censored import probability_of_improvement_ci
    from dqn_patrol.analysis.stats import fisher_exact

    ref = {r["mu"]: r for r in rows if r["part"] == "A" and r["gamma"] == 0.9}
    lines = [
        "## C. Potential-based shaping",
        "",
        "Theory (Ng et al. 1999): with F = gamma Phi(s') - Phi(s) the optimal policy is mu = 0's, so shaping "
        "should complete the loop as mu = 0 does, where eq. (7)'s bonus at mu = 0.5 does not. Each shaping is "
        "named by the signal its potential Phi is built from: "
        + "; ".join(f"{k}, {v}" for k, v in SHAPING_SIGNAL.items())
        + ".",
        "",
        "| mu | reward | completed | 95% CI | IQM learning steps to first loop [95% CI] |",
        "|---|---|---|---|---|",
        f"| 0 | eq. (7) | {_row(ref[0.0])} |",
    ]
    curves = [("mu = 0, eq. (7)", *steps_to_loop(runs[ref[0.0]["cell"]], budget))]
    for mu in (0.05, 0.5):
        lines.append(f"| {mu:g} | eq. (7) (bonus) | {_row(ref[mu])} |")
        if mu == 0.5:
            curves.append(("mu = 0.5, eq. (7)", *steps_to_loop(runs[ref[mu]["cell"]], budget)))
        for r in (r for r in rows if r["part"] == "C" and r["mu"] == mu):
            lines.append(f"| {mu:g} | shaping: {r['shaping']} | {_row(r)} |")
            if mu == 0.5:
                curves.append((f"mu = 0.5, shaping: {r['shaping']}", *steps_to_loop(runs[r["cell"]], budget)))
    shaped = {r["shaping"]: r for r in rows if r["part"] == "C" and r["mu"] == 0.5}
    if shaped:
        said = ", ".join(f"{k} {r['completed']}/{r['n_seeds']}" for k, r in shaped.items())
        lines += [
            "",
            f"Measured at mu = 0.5: {said}, against {ref[0.0]['completed']}/{ref[0.0]['n_seeds']} for mu = 0. The "
            "theorem is about the optimal policy, not about how soon DQN finds it: a shaping term that differs "
            "from mu = 0's rewards by +-mu around every safe cell can still slow learning down, while one built "
            "from the exact walking distance to the target, information the agent is not given, speeds it up. "
            "That is a result about a privileged signal, not a remedy for eq. (7)'s bonus.",
        ]
    k0, n0 = ref[0.0]["completed"], ref[0.0]["n_seeds"]
    for r in (r for r in rows if r["part"] == "C"):
        p = fisher_exact(r["completed"], r["n_seeds"], k0, n0)
        tests.append((f"C: completion, mu = {r['mu']:g} shaping: {r['shaping']} against mu = 0", p))
        eq = equivalence(r["completed"], r["n_seeds"], k0, n0, f"C, {r['shaping']} at mu = {r['mu']:g}", tests)
        lines.append(
            f"- mu = {r['mu']:g}, shaping: {r['shaping']}, against mu = 0: {r['completed']}/{r['n_seeds']} and "
            f"{k0}/{n0}, Fisher's exact test p = {p:.2g}; {eq}."
        )
    lines.append("")
    base = steps_to_loop(runs[ref[0.0]["cell"]], budget)[0]
    for label, times, _ in curves[1:]:
        p, ci = probability_of_improvement_ci(times, base)
        span = f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "n/a"
        lines.append(f"- P({label} reaches its first loop sooner than mu = 0) = {p:.2f} {span}.")
    plot_survival(curves, out / "shaping_km.png", budget, "Kaplan-Meier: time to the first greedy loop")
    lines += [
        "",
        "Probability of improvement: P(X < Y) + P(X = Y) / 2 over the runs of the two cells (Agarwal et al. 2021), "
        "censored runs at the budget, with a stratified-bootstrap 95% interval.",
        "",
        "![Kaplan-Meier curves](shaping_km.png)",
    ]
    return [*lines, ""]


def part_d(rows: list[dict[str, Any]], runs: dict[str, list[dict[str, Any]]], budget: int, tests: Tests) -> list[str]:
    d = [r for r in rows if r["part"] == "D"]
    never = next(r for r in rows if r["part"] == "A" and r["gamma"] == 0.9 and r["mu"] == 0.05)
    lines = [
        "## D. Changeable mu",
        "",
        "| schedule | completed | 95% CI | IQM learning steps to first loop [95% CI] |",
        "|---|---|---|---|",
        f"| mu = 0.05, never switched | {_row(never)} |",
    ]
    for r in (r for r in d if "mu_switch_step" in r and r.get("mu_switch_step")):
        lines.append(f"| mu = 0.05, 0 from learning step {r['mu_switch_step']} | {_row(r)} |")
    aa = {r["variant"]: r for r in d if r.get("variant")}
    if len(aa) == 2:
        from dqn_patrol.analysis.claims import censoring_bound
        from dqn_patrol.analysis.stats import sign_test

        t = {v: steps_to_loop(runs[aa[v]["cell"]], budget)[0] for v in aa}
        done = {v: steps_to_loop(runs[aa[v]["cell"]], budget)[1] for v in aa}
        same = int(np.sum(t["mu1e6"] == t["changeable"]))
        # The geometric-mean ratio (exp of the mean log ratio, as Table 2's claims), paired by seed; censored runs
        # make it the bound censoring_bound names, and the sign test beside it is exact under censoring.
        d = np.log(t["changeable"]) - np.log(t["mu1e6"])
        ratio = float(np.exp(d.mean()))
        lo, hi = interval([d], lambda x: float(np.exp(x.mean())))
        bound = censoring_bound(int((~done["changeable"]).sum()), int((~done["mu1e6"]).sum()))
        said = f" ({bound})" if bound else ""
        below, above, p = sign_test(t["mu1e6"], t["changeable"])
        tests.append(("D: A/A control, learning steps to the first loop, changeable against mu1e6 (sign test)", p))
        aa_eq = equivalence(aa["changeable"]["completed"], aa["changeable"]["n_seeds"], aa["mu1e6"]["completed"],
                            aa["mu1e6"]["n_seeds"], "D, A/A completion", tests)  # fmt: skip
        lines += [
            f"| mu1e6 (the A/A control's first arm) | {_row(aa['mu1e6'])} |",
            f"| changeable (1e-6, then 0 from step 500) | {_row(aa['changeable'])} |",
            "",
            f"A/A control: changeable over mu1e6, geometric-mean ratio of learning steps to the first loop (censored "
            f"runs at the budget): {ratio:.2f}{said}, paired 95% CI [{lo:.2f}, {hi:.2f}]; {same} of "
            f"{len(t['mu1e6'])} seeds reach their first loop at the same learning step in both; sign test on the "
            f"pairs (exact under censoring): changeable sooner in {above}, later in {below}, p = {p:.3g}. Completion, "
            f"changeable against mu1e6: {aa_eq}.",
        ]
    return [*lines, ""]


def part_e(rows: list[dict[str, Any]], out: Path) -> list[str]:
    lines = [
        "## E. Generality: maps, segments, mu",
        "",
        "| map | map_seed | segments | mu | completed | 95% CI | IQM learning steps to first loop [95% CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["part"] == "E"):
        lines.append(f"| {r['map']} | {r['map_seed']} | {r['segments']} | {r['mu']:g} | {_row(r)} |")
    plot_generality([r for r in rows if r["part"] == "E"], out / "generality.png")
    return [*lines, "", "![completion against segments, per map and mu](generality.png)", ""]


def plot_generality(rows: list[dict[str, Any]], path: Path) -> None:
    """Part E: completion rate against the number of segments, one line per map (and map seed) and mu."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for key in dict.fromkeys((r["map"], r["map_seed"], r["mu"]) for r in rows):
        pts = sorted((r for r in rows if (r["map"], r["map_seed"], r["mu"]) == key), key=lambda r: r["segments"])
        x = [r["segments"] for r in pts]
        ax.plot(x, [r["completion_rate"] for r in pts], marker="o", ls="-" if key[2] == 0 else "--",
                label=f"{key[0]} (map seed {key[1]}), mu = {key[2]:g}")  # fmt: skip
    ax.set_xscale("log", base=2)
    ax.set_xticks(sorted({r["segments"] for r in rows}), [str(s) for s in sorted({r["segments"] for r in rows})])
    ax.set_xlabel("segments (env.segments)")
    ax.set_ylabel("completion rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Generality: completion against segments")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


# runs.csv: one row per run, every per-run value the report is computed from (the report reads nothing else).
RUN_COLUMNS = ("cell", "seed", "first_greedy_loop_learn_step", "greedy_loop_completed", "total_training_steps",
               "env_steps", "final_loss", "loss_auc")  # fmt: skip


def write_runs(runs: dict[str, list[dict[str, Any]]], path: Path) -> None:
    from dqn_patrol.analysis.rows import write_rows

    write_rows(path, RUN_COLUMNS, ({"cell": name, **r} for name, rs in runs.items() for r in rs))


def read_runs(path: Path) -> dict[str, list[dict[str, Any]]]:
    """runs.csv back as each cell's runs, typed as metrics.json had them."""
    from dqn_patrol.analysis.rows import read_rows

    out: dict[str, list[dict[str, Any]]] = {}
    for row in read_rows(path):
        out.setdefault(row.pop("cell"), []).append(row)
    return out


def report(seeds: int, sweep: Path, out: Path, todo: list[Cell], env_steps: int) -> None:
    """Read every run of ``todo`` into ``out``/runs.csv, then write the report from that file alone."""
    budget = (env_steps - 200) // 5  # the learning steps of a run that uses its whole budget
    horizon = min(HORIZON, budget)  # part B's loss AUC (a smoke run's budget may be shorter)
    out.mkdir(parents=True, exist_ok=True)
    write_runs({cell.name: read_cell(cell, seeds, sweep, horizon) for cell in todo}, out / "runs.csv")
    render(seeds, out, todo, env_steps)


def render(seeds: int, out: Path, todo: list[Cell], env_steps: int) -> None:
    """study.md, cells.csv and the figures from ``out``/runs.csv: the committed runs.csv rebuilds the committed
    report (tests/test_study.py checks it)."""
    from dqn_patrol.analysis.stats import small_sample_warning

    budget = (env_steps - 200) // 5
    horizon = min(HORIZON, budget)
    runs = read_runs(out / "runs.csv")
    rows = [summarise(cell, runs[cell.name], budget) for cell in todo]
    tests: Tests = []
    walls = json.loads((out / "wall.json").read_text()) if (out / "wall.json").is_file() else []
    columns = list(dict.fromkeys(k for r in rows for k in r))
    with (out / "cells.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    small = (
        f" **With {seeds} seeds a cell the intervals mean little.**" if small_sample_warning(np.arange(seeds)) else ""
    )
    lines = [
        "# The study (`make study`)",
        "",
        f"{len(todo)} cells x {seeds} seeds (seeds 0..{seeds - 1} in every cell), plain DQN on ring30 unless "
        f"stated, {env_steps:,} env steps a run at most. Completed: the greedy patrol completed the loop before the "
        "budget (exact Clopper-Pearson 95% interval). Learning steps to the first greedy loop: a run that never "
        "completed one counts at the budget (censored), summarised by the interquartile mean with a 95% "
        'percentile-bootstrap interval (10,000 resamples); "lower bound" marks an IQM whose middle half holds a '
        f"censored run.{small}",
        "",
        "The budget asks how soon DQN completes a loop, not where it ends up: at this budget even mu = 0 completes "
        "in only part of its runs (part A), so a cell's completion mixes learning speed with the final policy. The "
        "mechanism study (`experiments/mechanism/mechanism.md`) runs every seed to 120,000 env steps and scores the "
        "final weights.",
        "",
    ]
    if walls:
        lines += [
            f"Training took {sum(walls) / 60:.1f} min on this machine's 2 CPUs, two cells at a time (the sum over "
            f"{len(walls)} invocation{'s' if len(walls) != 1 else ''} of `python -m experiments.study`).",
            "",
        ]
    parts = {r["part"] for r in rows}
    if "A" in parts:
        lines += part_a(rows, out, tests)
        lines += part_a_survival(rows, runs, budget, out)
    if "F" in parts:
        lines += part_f(rows, tests)
    if "B" in parts:
        lines += part_b(rows, runs, horizon, out)
    if "C" in parts and "A" in parts:
        lines += part_c(rows, runs, budget, out, tests)
    if "D" in parts and "A" in parts:
        lines += part_d(rows, runs, budget, tests)
    if "E" in parts:
        lines += part_e(rows, out)
    lines += multiplicity(tests)
    (out / "study.md").write_text("\n".join(lines))
    print("\n".join(lines))


def multiplicity(tests: Tests) -> list[str]:
    """Every p value above in two families, each Holm-adjusted (Holm 1979): the difference tests, and the
    equivalence tests. A finding of the study is one that survives this."""
    from dqn_patrol.analysis.stats import holm

    if not tests:
        return []
    lines = [
        "## Every test of the study, Holm-adjusted by family",
        "",
        f"The {len(tests)} p values printed above in two families, each adjusted as one (Holm 1979): a difference is "
        'claimed only where its adjusted p is below 0.05, and a "no difference" only where the equivalence test\'s '
        f"adjusted p (TOST within +-{MARGIN:g}) is.",
        "",
        "| test | p | Holm-adjusted p (within its family) |",
        "|---|---|---|",
    ]
    for family in (lambda w: not w.startswith(TOST), lambda w: w.startswith(TOST)):
        chosen = [(what, p) for what, p in tests if family(what)]
        for (what, p), adj in zip(chosen, holm([p for _, p in chosen]), strict=True):
            lines.append(f"| {what} | {p:.3g} | {adj:.3g} |")
    return [*lines, ""]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.study", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--jobs", type=int, default=2, help="cells trained at once (one per core)")
    parser.add_argument("--parts", default=PARTS, help="which parts to run, e.g. A or AC")
    parser.add_argument("--budget", type=int, default=BUDGET, help="env steps a run (smaller: a smoke run)")
    parser.add_argument("--sweep", type=Path, default=None, help="default multirun/study/seeds<S>")
    parser.add_argument("--out", type=Path, default=None, help="default experiments/study for the full study")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.jobs < 1 or args.budget < 1 or not set(args.parts) <= set(PARTS):
        print(f"error: --seeds, --jobs and --budget must be >= 1, --parts letters of {PARTS}", file=sys.stderr)
        sys.exit(2)
    todo = [c for c in cells(args.budget) if c.part in args.parts]
    sweep = args.sweep or SWEEP / f"seeds{args.seeds}" / f"budget{args.budget}"
    full = args.seeds == SEEDS and set(args.parts) == set(PARTS) and args.budget == BUDGET
    out = args.out or (OUT if full else sweep / "report")
    fresh = [c for c in todo if not finished(sweep / c.name, args.seeds)]
    t0 = time.perf_counter()
    run(todo, args.seeds, sweep, args.jobs)
    walls = sweep / "wall.json"  # the seconds of each invocation that trained: an interrupted study's add up
    seconds = json.loads(walls.read_text()) if walls.is_file() else []
    if fresh:
        seconds.append(round(time.perf_counter() - t0, 1))
        walls.write_text(json.dumps(seconds))
    out.mkdir(parents=True, exist_ok=True)
    (out / "wall.json").write_text(json.dumps(seconds))
    report(args.seeds, sweep, out, todo, args.budget)


if __name__ == "__main__":
    main()
