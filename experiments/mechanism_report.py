"""The mechanism study's measures (per run) and its report: the five predictions of design.md, tested as written.

Measures 1-3 come from each run's ``metrics.json``. Measure 4 loads the final weights and compares the learned Q
with the exact Q* (:mod:`dqn_patrol.optimum`, at the run's mu and gamma) on the states of the optimal patrol:
the go action is the optimal one, the loiter action the best other one under Q*. Measure 5 drives the final
greedy patrol again (it must end as the run's own did) and asks whether its cycle lies on bonus cells.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dqn_patrol.analysis.rows import read_rows, write_rows
from experiments.mechanism import (
    ALGOS,
    ALPHA,
    DESIGN_COMMIT,
    GAMMAS,
    MARGIN,
    RATIOS,
    Job,
    mu_of,
    seed_dirs,
)

if TYPE_CHECKING:
    from experiments.mechanism import Pilot

# The runs.csv columns, in order: a cell's factors, then the measures of design.md.
COLUMNS = (
    "algo", "gamma", "r", "mu", "seed", "budget", "final_completed", "best_completed", "first_loop_env_step",
    "final_end", "final_segments", "safe_cycle", "q_err_go", "q_err_loiter", "route_states", "final_loss",
)  # fmt: skip


# ----------------------------------------------------------------------------------------------- measures


def q_errors(q: np.ndarray, q_star: np.ndarray, go: np.ndarray) -> tuple[float, float]:
    """Mean over the route of Q - Q* on the go action and on the loiter action (the best other one under Q*).

    ``q`` and ``q_star`` are (N, A) over the route's states, ``go`` the optimal actions (N,).
    """
    rows = np.arange(len(go))
    others = q_star.copy()
    others[rows, go] = -np.inf
    loiter = others.argmax(axis=1)
    err = q - q_star
    return float(err[rows, go].mean()), float(err[rows, loiter].mean())


def cycle_on_bonus_cells(env: Any, path: list[tuple[int, int]]) -> bool:
    """Whether the cycle that ended a greedy patrol (its last cell seen before in the same segment) lies wholly on
    cells where eq. (7) pays the bonus, on the grid of the segment it is caught in (``env`` as the patrol left it)."""
    from dqn_patrol.env.reward import bonus_mask

    start = max(i for i in range(len(path) - 1) if path[i] == path[-1])
    bonus = bonus_mask(env.grid)
    return all(bool(bonus[c]) for c in path[start:-1])


class CellTruth:
    """The exact solution of one cell's MDP and its optimal route, shared by the cell's seeds."""

    def __init__(self, env: Any, mu: float) -> None:
        from dqn_patrol.optimum import build_model, optimal_patrol, solve

        self.model = build_model(env)
        self.sol = solve(self.model, mu)
        route = optimal_patrol(env, self.model, self.sol)  # its states and what the env showed in each
        self.states, self.obs = route.states, route.observations
        self.q_star = self.sol.q[:, self.states].T
        self.go = self.sol.policy[self.states]


def measure_run(seed_dir: Path, truth: CellTruth | None) -> dict[str, Any]:
    """Measures 1-5 of one finished run (``truth``: its cell's, built from the first run if None)."""
    from dqn_patrol.evaluate import load_policy
    from dqn_patrol.patrol import greedy_patrol

    m = json.loads((seed_dir / "metrics.json").read_text())
    policy = load_policy(seed_dir)
    if truth is None:
        truth = CellTruth(policy.env, float(m["mu"]))
    q = policy.learner.q(truth.obs[None], noisy=False)[0].cpu().numpy().astype(np.float64)
    go_err, loiter_err = q_errors(q, truth.q_star, truth.go)
    patrol = greedy_patrol(policy.env, policy)
    if (patrol.completed, patrol.segments_reached) != (m["greedy_loop_completed"], m["greedy_segments_reached"]):
        raise SystemExit(f"error: {seed_dir}: the final greedy patrol, driven again, differs from the run's own")
    safe = cycle_on_bonus_cells(policy.env, patrol.path) if patrol.reason == "cycle" else None
    return {
        "seed": m["seed"],
        "final_completed": bool(m["greedy_loop_completed"]),
        "best_completed": bool(m["best_greedy_loop_completed"]),
        "first_loop_env_step": m["first_greedy_loop_env_step"],
        "final_end": patrol.reason,
        "final_segments": patrol.segments_reached,
        "safe_cycle": safe,
        "q_err_go": round(go_err, 6),
        "q_err_loiter": round(loiter_err, 6),
        "route_states": len(truth.states),
        "final_loss": m["final_loss"],
        "_truth": truth,
    }


def measure_job(job: Job, sweep: Path) -> list[dict[str, Any]]:
    """Every run of one cell, with the cell's factors."""
    from experiments.mechanism import parse_cell

    algo, r, gamma = parse_cell(job.name)
    budget = int(next(o for o in job.overrides if o.startswith("train.max_env_steps=")).split("=")[1])
    rows, truth = [], None
    for d in seed_dirs(sweep / job.name, job.first_seed, job.seeds):
        row = measure_run(d, truth)
        truth = row.pop("_truth")
        rows.append({"algo": algo, "gamma": gamma, "r": r, "mu": mu_of(r, gamma), "budget": budget, **row})
    return rows


def measure_all(jobs: list[Job], sweep: Path) -> list[dict[str, Any]]:
    import logging

    # A run trained before an edit elsewhere in the package warns that its code differs; measure_run drives each
    # final greedy patrol again and refuses a run whose patrol this code does not reproduce, a sharper check.
    logging.getLogger("dqn_patrol.run.resume").setLevel(logging.ERROR)
    return [row for job in jobs for row in measure_job(job, sweep)]


# ------------------------------------------------------------------------------------------------- tests


def cell_runs(rows: list[dict[str, Any]], algo: str, r: float, gamma: float) -> list[dict[str, Any]]:
    return [x for x in rows if x["algo"] == algo and x["r"] == r and x["gamma"] == gamma]


def completions(rows: list[dict[str, Any]], key: str = "final_completed") -> tuple[int, int]:
    return sum(bool(x[key]) for x in rows), len(rows)


def verdict(p_adj: float, p_opposite_adj: float | None, equivalent: bool = False) -> str:
    if p_adj < ALPHA:
        return "confirmed"
    if (p_opposite_adj is not None and p_opposite_adj < ALPHA) or equivalent:
        return "refuted"
    return "undecided"


def judge(family: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Holm over a prediction's family, each way ("p" in the predicted direction, "p_opp" the other), and each
    test's verdict: refuted also by TOST equivalence where a test has it, undecided where it had no runs."""
    from dqn_patrol.analysis.stats import holm

    adjusted = zip(family, holm([x["p"] for x in family]), holm([x["p_opp"] for x in family]), strict=True)
    for x, a, b in adjusted:
        said = verdict(a, b, bool(x.get("equivalent")) and a >= ALPHA) if x.get("n", 1) else "undecided (no failures)"
        x |= {"p_adj": a, "p_opp_adj": b, "verdict": said}
    return family


def p1(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """P1: for dqn at r = 0.9, completion under 50% (exact binomial test, one-sided; Holm over the gammas)."""
    from dqn_patrol.analysis.stats import binomial_p, clopper_pearson

    out: list[dict[str, Any]] = []
    for gamma in GAMMAS:
        k, n = completions(cell_runs(rows, "dqn", 0.9, gamma))
        upper = clopper_pearson(k, n, level=1 - 2 * ALPHA)[1]  # the one-sided 95% upper bound
        out.append({"gamma": gamma, "k": k, "n": n, "upper": upper, "p": binomial_p(k, n, 0.5, "less"),
                    "p_opp": binomial_p(k, n, 0.5, "greater")})  # fmt: skip
    return judge(out)


def pairwise(rows: list[dict[str, Any]], better: str, worse: str, key: str = "final_completed") -> list[dict[str, Any]]:
    """P2 / P3: ``better`` completes more often than ``worse`` at r in {0.7, 0.8, 0.9} and both gammas (one-sided
    Fisher, Holm over the 6 cells); a cell not rejected gets TOST at the margin. ``key``: the completion measure
    (the design's is the final patrol's; the best periodic patrol's is the exploratory look beside it)."""
    from dqn_patrol.analysis.stats import fisher_greater, tost_proportions

    out: list[dict[str, Any]] = []
    for gamma in GAMMAS:
        for r in (0.7, 0.8, 0.9):
            kb, nb = completions(cell_runs(rows, better, r, gamma), key)
            kw, nw = completions(cell_runs(rows, worse, r, gamma), key)
            eq = tost_proportions(kb, nb, kw, nw, MARGIN)
            out.append({"gamma": gamma, "r": r, "kb": kb, "nb": nb, "kw": kw, "nw": nw,
                        "p": fisher_greater(kw, nw, kb, nb), "p_opp": fisher_greater(kb, nb, kw, nw),
                        "tost_p": max(eq.p_low, eq.p_high), "equivalent": eq.equivalent})  # fmt: skip
    return judge(out)


def failures(rows: list[dict[str, Any]], algo: str) -> list[dict[str, Any]]:
    """The runs of ``algo`` whose final patrol fails where the optimum completes the loop (r < 1)."""
    return [x for x in rows if x["algo"] == algo and x["r"] < 1 and not x["final_completed"]]


def p4(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """P4: among failing runs at r < 1, the loiter action's Q - Q* exceeds the go action's (the exact one-sided
    Wilcoxon signed-rank test: the two-sided p halved when the ranks lean the predicted way; Holm over the algos)."""
    from dqn_patrol.analysis.stats import wilcoxon_greater

    out: list[dict[str, Any]] = []
    for algo in ALGOS:
        fail = failures(rows, algo)
        loiter = np.array([x["q_err_loiter"] for x in fail])
        go = np.array([x["q_err_go"] for x in fail])
        if len(fail) == 0:
            out.append({"algo": algo, "n": 0, "median_go": None, "median_loiter": None, "median_diff": None,
                        "p": 1.0, "p_opp": 1.0})  # fmt: skip
            continue
        p, p_opp = wilcoxon_greater(loiter, go)
        d = loiter - go
        out.append({"algo": algo, "n": len(fail), "median_go": float(np.median(go)),
                    "median_loiter": float(np.median(loiter)), "median_diff": float(np.median(d)),
                    "share_above": float((d > 0).mean()), "p": p, "p_opp": p_opp})  # fmt: skip
    return judge(out)


def p5(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """P5: at r < 1 at least 80% of failures are cycles on bonus cells (exact binomial test of the share > 0.8,
    with its one-sided 95% lower bound; Holm over the algos)."""
    from dqn_patrol.analysis.stats import binomial_p, clopper_pearson

    out: list[dict[str, Any]] = []
    for algo in ALGOS:
        fail = failures(rows, algo)
        k, n = sum(bool(x["safe_cycle"]) for x in fail), len(fail)
        lower = clopper_pearson(k, n, level=1 - 2 * ALPHA)[0] if n else None
        p = binomial_p(k, n, 0.8, "greater") if n else 1.0
        p_opp = binomial_p(k, n, 0.8, "less") if n else 1.0
        kinds = {kind: sum(x["final_end"] == kind for x in fail) for kind in ("cycle", "collision", "step cap")}
        out.append({"algo": algo, "k": k, "n": n, "lower": lower, "p": p, "p_opp": p_opp, "kinds": kinds})
    return judge(out)


def tost_at_zero(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """At r = 0 each pair of algos at each gamma: TOST on the completion difference at the margin."""
    from dqn_patrol.analysis.stats import tost_proportions

    out: list[dict[str, Any]] = []
    for gamma in GAMMAS:
        for i, a in enumerate(ALGOS):
            for b in ALGOS[i + 1 :]:
                ka, na = completions(cell_runs(rows, a, 0.0, gamma))
                kb, nb = completions(cell_runs(rows, b, 0.0, gamma))
                eq = tost_proportions(ka, na, kb, nb, MARGIN)
                out.append({"gamma": gamma, "a": a, "b": b, "ka": ka, "na": na, "kb": kb, "nb": nb,
                            "diff": eq.estimate, "ci": eq.interval, "p": max(eq.p_low, eq.p_high),
                            "equivalent": eq.equivalent})  # fmt: skip
    return out


# ------------------------------------------------------------------------------------------------- report


def _p(p: float) -> str:
    return f"{p:.2g}" if p < 0.001 else f"{p:.3f}"


def _pct(k: int, n: int) -> str:
    from dqn_patrol.analysis.stats import clopper_pearson

    lo, hi = clopper_pearson(k, n)
    return f"{k}/{n} [{100 * lo:.0f}%, {100 * hi:.0f}%]"


def _first_loop(runs: list[dict[str, Any]]) -> str:
    """Env steps to the first greedy loop, censored at the budget: the Kaplan-Meier median, and the IQM with its
    stratified-bootstrap 95% interval, a lower bound where censored runs sit in its middle half."""
    from dqn_patrol.analysis.censored import censored_iqm, km_median
    from dqn_patrol.analysis.stats import iqm, stratified_bootstrap_ci

    times = np.array([x["first_loop_env_step"] if x["first_loop_env_step"] is not None else x["budget"] for x in runs])
    observed = np.array([x["first_loop_env_step"] is not None for x in runs])
    median = km_median(times, observed)
    km = f"> {runs[0]['budget']:,} (lower bound)" if median is None else f"{median:,.0f}"
    value, ci = stratified_bootstrap_ci([times.astype(float)], iqm)
    span = f" [{ci[0]:,.0f}, {ci[1]:,.0f}]" if ci else ""
    bound = " (lower bound)" if censored_iqm(times, observed).lower_bound else ""
    return f"{km} | {value:,.0f}{span}{bound}"


def _median(values: list[float]) -> str:
    return f"{np.median(values):+.3f}" if values else "-"


def cell_table(rows: list[dict[str, Any]], gamma: float) -> list[str]:
    lines = [
        "| algo | r | mu | final completion [95% CI] | best periodic patrol completed | env steps to first loop: "
        "KM median | IQM [95% CI] | failures: cycles on bonus cells | median Q - Q*, go / loiter (all runs) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for algo in ALGOS:
        for r in RATIOS:
            runs = cell_runs(rows, algo, r, gamma)
            k, n = completions(runs)
            kb, _ = completions(runs, "best_completed")
            fail = [x for x in runs if not x["final_completed"]]
            safe = sum(bool(x["safe_cycle"]) for x in fail)
            errs = f"{_median([x['q_err_go'] for x in runs])} / {_median([x['q_err_loiter'] for x in runs])}"
            lines.append(
                f"| {algo} | {r:g} | {mu_of(r, gamma):g} | {_pct(k, n)} | {kb}/{n} | {_first_loop(runs)} | "
                f"{safe}/{len(fail)} | {errs} |"
            )
    return lines


def plot_boundary(rows: list[dict[str, Any]], path: Path) -> None:
    from dqn_patrol.analysis.figures import axes_grid, save_figure
    from dqn_patrol.analysis.stats import clopper_pearson

    fig, axes = axes_grid(len(GAMMAS))
    for ax, gamma in zip(axes, GAMMAS, strict=False):
        for j, algo in enumerate(ALGOS):
            ks = [completions(cell_runs(rows, algo, r, gamma)) for r in RATIOS]
            y = np.array([k / n for k, n in ks])
            ci = np.array([clopper_pearson(k, n) for k, n in ks])
            x = np.array(RATIOS) + (j - 1) * 0.012
            bar = ax.errorbar(
                x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker="os^"[j], capsize=3, label=f"{algo}, final"
            )
            best = [completions(cell_runs(rows, algo, r, gamma), "best_completed") for r in RATIOS]
            ax.plot(x, [k / n for k, n in best], ls="--", marker="os^"[j], mfc="none", color=bar[0].get_color(),
                    alpha=0.7, label=f"{algo}, best periodic patrol")  # fmt: skip
        ax.axvline(1.0, color="tab:red", ls="--", label="optimum stops: mu = 1 - gamma")
        ax.set_title(f"gamma = {gamma:g}")
        ax.set_xlabel("r = mu / (1 - gamma)")
        ax.set_ylabel("share of seeds completing the loop")
        ax.set_ylim(-0.05, 1.05)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    save_figure(fig, path, dpi=110)


def commit_of(path: Path) -> str:
    """The commit that last changed ``path`` (the design's), checked against DESIGN_COMMIT."""
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h", "--", str(path)], capture_output=True, text=True,
                             cwd=path.parent, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return DESIGN_COMMIT
    return out or DESIGN_COMMIT


def predictions(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Every prediction's tests, computed once (P4's exact Wilcoxon over hundreds of runs takes seconds)."""
    return {
        "P1": p1(rows),
        "P2": pairwise(rows, "double", "dqn"),
        "P3": pairwise(rows, "nstep", "double"),
        "P4": p4(rows),
        "P5": p5(rows),
    }


def summary(tested: dict[str, list[dict[str, Any]]]) -> list[str]:
    """One line per prediction: how many of its tests came out confirmed, refuted or undecided."""
    cells = tested["P2"] + tested["P3"]
    floor = sum(max(x["kb"] / x["nb"], x["kw"] / x["nw"]) <= 2 / 40 for x in cells)

    def count(results: list[dict[str, Any]]) -> str:
        kinds = [x["verdict"].split(" (")[0] for x in results]
        return ", ".join(f"{k} {kinds.count(k)}" for k in ("confirmed", "refuted", "undecided") if kinds.count(k))

    return [
        f"- P1, the learned boundary lies below the optimum's (dqn at r = 0.9 under 50%, 2 cells): "
        f"{count(tested['P1'])}.",
        f"- P2, Double DQN completes more often than DQN (6 cells): {count(tested['P2'])}.",
        f"- P3, n-step completes more often than Double DQN (6 cells): {count(tested['P3'])}.",
        f"- P4, failing runs overestimate loitering against going (3 algos): {count(tested['P4'])}.",
        f"- P5, at least 80% of failures are cycles on bonus cells (3 algos): {count(tested['P5'])}.",
        f"- Of P2's and P3's 12 refutable cells, {floor} have both arms at 2 of 40 or fewer on the final patrol: there "
        "the TOST equivalence that refutes is a floor, where the final patrol tells no algorithm apart (see the "
        "exploratory section).",
    ]


def report_lines(
    rows: list[dict[str, Any]], pilots: list[dict[str, Any]], wall: dict[str, Any], seeds: int
) -> list[str]:
    design = Path(__file__).resolve().parent / "mechanism" / "design.md"
    changed = commit_of(design)
    tested = predictions(rows)
    candidates = sorted(map(int, pilots[0]["completed"]))  # the pilot's candidate budgets
    registered = f"`{DESIGN_COMMIT}`" + (
        "" if changed.startswith(DESIGN_COMMIT) else f" (design.md changed since, at `{changed}`)"
    )
    lines = [
        "# Why DQN loiters below the exact threshold (`make mechanism`)",
        "",
        f"Pre-registered in [design.md](design.md), committed at {registered} before any of these runs, the pilot "
        f"included. {len(ALGOS)} algos x {len(RATIOS)} ratios r = mu / (1 - gamma) x {len(GAMMAS)} gammas, "
        f"{seeds} seeds a cell (seeds 0..{seeds - 1}, one batch), ring30 with 16 segments, `train.stop_on_loop=false`, "
        "a greedy patrol every 2,000 env steps. The exact optimum stops reaching targets at r = 1 (mu* = 1 - gamma "
        "on every segment): below it, every loiter is a learning failure.",
        "",
        f"Training took {sum(wall['train_s']) / 60:.0f} min on this machine's 2 CPUs, {wall['jobs']} jobs at a time "
        f"(the sum over {len(wall['train_s'])} invocation{'s' if len(wall['train_s']) != 1 else ''} of "
        "`python -m experiments.mechanism` that trained).",
        "",
        "## Verdicts",
        "",
        *summary(tested),
        "",
        "## Budget (the pilot)",
        "",
        "dqn at mu = 0, seeds 1000..1019 (not in the analysis), one run to 120,000 env steps; the budget is the "
        "smallest candidate at which 18 of 20 greedy patrols there complete the loop.",
        "",
        f"| gamma | completed at {' / '.join(f'{b // 1000:g}k' for b in candidates)} | budget | check |",
        "|---|---|---|---|",
    ]
    for p in pilots:
        done = " / ".join(f"{p['completed'][str(b)]}" for b in candidates)
        short = "" if p["reached"] else " (mu = 0 fell short of 90% there)"
        lines.append(f"| {p['gamma']:g} | {done} | {p['budget']:,}{short} | {p['check']} |")
    for gamma in GAMMAS:
        lines += ["", f"## Cells at gamma = {gamma:g}", "", *cell_table(rows, gamma)]
    lines += [
        "",
        "Final completion: the greedy patrol with the weights at the budget (exact Clopper-Pearson 95% interval). "
        "Best periodic patrol: any of the runs' patrols every 2,000 env steps completed the loop (Henderson et al. "
        "2018: the final weights are not the best ones). First loop: the greedy checks of training, censored at the "
        "budget (Kaplan-Meier; a median beyond the budget is a lower bound). Q - Q*: the final network against the "
        "exact Q* on the optimal patrol's states, the go action the optimal one and the loiter action the best "
        "other one.",
        "",
        "## The predictions",
        "",
        "Each test one-sided at alpha = 0.05, Holm within its family; confirmed when it rejects after Holm, refuted "
        "when the opposite one-sided test (for P2 and P3 also TOST equivalence at margin 0.25) holds, else undecided.",
        "",
        "**P1 (the boundary lies below the optimum's): dqn at r = 0.9 completes under 50%.**",
        "",
        "| gamma | completed | one-sided 95% upper bound | p (binomial, < 0.5) | Holm p | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for x in tested["P1"]:
        lines.append(
            f"| {x['gamma']:g} | {x['k']}/{x['n']} | {100 * x['upper']:.0f}% | {_p(x['p'])} | {_p(x['p_adj'])} | "
            f"{x['verdict']} |"
        )
    for name, better, worse in (("P2 (Double DQN moves it toward the optimum)", "double", "dqn"),
                                ("P3 (n-step moves it further)", "nstep", "double")):  # fmt: skip
        key = name[:2]
        lines += [
            "",
            f"**{name}: {better} completes more often than {worse}.**",
            "",
            f"| gamma | r | {better} | {worse} | p (Fisher, one-sided) | Holm p | opposite side's Holm p | TOST p "
            "(margin 0.25) | verdict |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for x in tested[key]:
            lines.append(
                f"| {x['gamma']:g} | {x['r']:g} | {x['kb']}/{x['nb']} | {x['kw']}/{x['nw']} | {_p(x['p'])} | "
                f"{_p(x['p_adj'])} | {_p(x['p_opp_adj'])} | {_p(x['tost_p'])} | {x['verdict']} |"
            )
    lines += [
        "",
        "**P4 (failures overestimate loitering): in runs that fail at r < 1, Q - Q* on the loiter action exceeds "
        "that on the go action.**",
        "",
        "| algo | failing runs | median Q - Q*, go | loiter | median difference | share loiter > go | p (Wilcoxon, "
        "one-sided) | Holm p | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for x in tested["P4"]:
        if not x["n"]:
            lines.append(f"| {x['algo']} | 0 | - | - | - | - | - | - | {x['verdict']} |")
            continue
        lines.append(
            f"| {x['algo']} | {x['n']} | {x['median_go']:+.3f} | {x['median_loiter']:+.3f} | {x['median_diff']:+.3f} | "
            f"{100 * x['share_above']:.0f}% | {_p(x['p'])} | {_p(x['p_adj'])} | {x['verdict']} |"
        )
    lines += [
        "",
        "**P5 (failures are safe cycles): at r < 1, at least 80% of failures are cycles on bonus cells.**",
        "",
        "| algo | cycles on bonus cells / failures | one-sided 95% lower bound | ends: cycle / collision / step cap | "
        "p (binomial, > 0.8) | Holm p | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in tested["P5"]:
        low = "-" if x["lower"] is None else f"{100 * x['lower']:.0f}%"
        kinds = " / ".join(str(v) for v in x["kinds"].values())
        lines.append(
            f"| {x['algo']} | {x['k']}/{x['n']} | {low} | {kinds} | {_p(x['p'])} | {_p(x['p_adj'])} | {x['verdict']} |"
        )
    lines += [
        "",
        "**No difference at r = 0 (TOST, margin 0.25 on the completion difference, 90% Newcombe interval).**",
        "",
        "| gamma | pair | completed | difference [90% CI] | TOST p | equivalent |",
        "|---|---|---|---|---|---|",
    ]
    for x in tost_at_zero(rows):
        lines.append(
            f"| {x['gamma']:g} | {x['a']} - {x['b']} | {x['ka']}/{x['na']} - {x['kb']}/{x['nb']} | {x['diff']:+.2f} "
            f"[{x['ci'][0]:+.2f}, {x['ci'][1]:+.2f}] | {_p(x['p'])} | {'yes' if x['equivalent'] else 'no'} |"
        )
    lines += [
        "",
        "## Exploratory, not pre-registered: the best periodic patrol",
        "",
        "The final patrol is the design's primary measure, and it is unstable: at mu = 0, where nothing pays for "
        "loitering, "
        + "; ".join(
            "{} at gamma {:g} completes {}/{} with its final weights and {}/{} at some periodic patrol".format(
                a,
                g,
                *completions(cell_runs(rows, a, 0.0, g)),
                *completions(cell_runs(rows, a, 0.0, g), "best_completed"),
            )
            for g in GAMMAS
            for a in ALGOS
        )
        + ". Many of P2's and P3's cells sit at 0/40 on the final patrol, where no algorithm can be told apart. "
        "The same one-sided Fisher tests with Holm on the best periodic patrol (measure 3), decided after seeing "
        "the results and so only a lead for a new pre-registered study:",
        "",
        "| test | gamma | r | better | worse | p (Fisher, one-sided) | Holm p |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, better, worse in (
        ("P2 on the best patrol", "double", "dqn"),
        ("P3 on the best patrol", "nstep", "double"),
    ):
        for x in pairwise(rows, better, worse, "best_completed"):
            lines.append(
                f"| {name} | {x['gamma']:g} | {x['r']:g} | {better} {x['kb']}/{x['nb']} | "
                f"{worse} {x['kw']}/{x['nw']} | {_p(x['p'])} | {_p(x['p_adj'])} |"
            )
    lines += [
        "",
        "**r = 1.1** (the optimum never completes; descriptive): "
        + "; ".join(
            f"{algo} at gamma {g:g} {completions(cell_runs(rows, algo, 1.1, g))[0]}/"
            f"{completions(cell_runs(rows, algo, 1.1, g))[1]}"
            for g in GAMMAS
            for algo in ALGOS
        )
        + ".",
        "",
        "![completion against r: final patrol (solid, 95% intervals), best periodic one (dashed)](boundary.png)",
        "",
    ]
    return lines


def report(pilots: list[Pilot], jobs: list[Job], sweep: Path, out: Path, needed: int, workers: int) -> None:
    """Measure every run, write runs.csv, pilot.json, boundary.png and mechanism.md to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = measure_all(jobs, sweep)
    write_rows(out / "runs.csv", COLUMNS, rows)
    pilot = [{"gamma": p.gamma, "completed": {str(b): k for b, k in p.completed.items()}, "budget": p.budget,
              "reached": p.reached, "check": p.check, "needed": needed} for p in pilots]  # fmt: skip
    (out / "pilot.json").write_text(json.dumps(pilot, indent=1) + "\n")
    walls = sweep / "wall.json"
    seconds = json.loads(walls.read_text()) if walls.is_file() else []  # none: every run was there before
    (out / "wall.json").write_text(json.dumps({"train_s": seconds, "jobs": workers}) + "\n")
    render(out, jobs[0].seeds)


def render(out: Path, seeds: int) -> None:
    """mechanism.md and boundary.png from the committed files alone (runs.csv, pilot.json, wall.json)."""
    rows = read_rows(out / "runs.csv")
    pilots = json.loads((out / "pilot.json").read_text())
    wall = json.loads((out / "wall.json").read_text())
    plot_boundary(rows, out / "boundary.png")
    (out / "mechanism.md").write_text("\n".join(report_lines(rows, pilots, wall, seeds)))
    print(f"mechanism: report in {out / 'mechanism.md'}", file=sys.stderr)
