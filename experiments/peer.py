"""``python -m experiments.peer`` (``make peer``): the project's DQN against Stable-Baselines3's on ring30 at mu = 0.

The comparison pre-registered in ``experiments/peer/design.md``: the project's 20 seeds in one batched job
(``python -m dqn_patrol.train``), SB3's 20 seeds one process each (``experiments/peer_sb3.py``), at most
``--jobs`` processes at once; then ``runs.csv`` (one row per run) and ``report.md`` (every figure computed from
``runs.csv``, with the design's commit, the CPU and the wall time). Runs go to ``multirun/peer/seeds<S>_budget<B>/``;
a finished run is read, not trained again, so an interrupted comparison continues where it stopped. Only the
design's own seeds and budget write ``experiments/peer/``; a smaller one (``--seeds 2 --budget 3000``) writes its
report beside its runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from experiments.machine import cpu_model

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "peer"
DESIGN = OUT / "design.md"
SWEEP = ROOT / "multirun" / "peer"
SIDES = ("project", "sb3")
# The design's settings (experiments/peer/design.md): change them only with a new, committed design.
SEEDS = 20
BUDGET = 60_000  # env steps a run
SETTINGS = ["mu=0", "agent.loss=huber", "agent.max_grad_norm=10", "train.max_episodes=1000000000"]
SETTINGS += ["train.stop_on_loop=false"]
COMPLETION_MARGIN = 0.25  # on (project's share of final greedy loops) - (SB3's)
RATIO_MARGIN = (0.5, 2.0)  # on (project's KM median env steps to the first greedy loop) / (SB3's)
ALPHA = 0.05
COLUMNS = [
    "side",
    "seed",
    "budget_env_steps",
    "env_steps",
    "learning_steps",
    "episodes",
    "first_greedy_loop_env_step",
    "first_greedy_loop_learn_step",
    "final_greedy_completed",
    "final_greedy_segments",
    "final_greedy_end",
    "wall_s",
]


def overrides(budget: int) -> list[str]:
    return [*SETTINGS, f"train.max_env_steps={budget}"]


# ---------------------------------------------------------------------------------------------------- running


def project_rows(run_dir: Path, seeds: int) -> list[dict[str, Any]] | None:
    """The project side's rows from its seeds' metrics.json, or None while any seed has none."""
    rows = []
    for s in range(seeds):
        path = run_dir / (f"seed{s}" if seeds > 1 else "") / "metrics.json"
        if not path.exists():
            return None
        m = json.loads(path.read_text())
        rows.append(
            {
                "side": "project",
                "seed": m["seed"],
                "budget_env_steps": None,  # filled in by the caller
                "env_steps": m["env_steps"],
                "learning_steps": m["total_training_steps"],
                "episodes": m["episodes"],
                "first_greedy_loop_env_step": m["first_greedy_loop_env_step"],
                "first_greedy_loop_learn_step": m["first_greedy_loop_learn_step"],
                "final_greedy_completed": m["greedy_loop_completed"],
                "final_greedy_segments": m["greedy_segments_reached"],
                "final_greedy_end": m["greedy_end"],
                "wall_s": m["operation_time_s"],
            }
        )
    return rows


def _run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` with its output into ``log``; its wall seconds. A failure is one line naming the log."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with log.open("a") as fh:
        done = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT, check=False)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed (exit {done.returncode}); see {log}")
    return time.perf_counter() - t0


def run(seeds: int, budget: int, sweep: Path, jobs: int) -> dict[str, float]:
    """Train what is not finished yet, ``jobs`` processes at once; the wall seconds of each job run now."""
    py = sys.executable
    todo: dict[str, list[str]] = {}
    if project_rows(sweep / "project", seeds) is None:
        cmd = [py, "-m", "dqn_patrol.train", *overrides(budget), "seed=0", f"train.num_seeds={seeds}"]
        todo["project"] = [*cmd, "train.progress=false", f"hydra.run.dir={sweep / 'project'}"]
    for s in range(seeds):
        out = sweep / "sb3" / f"seed{s}.json"
        if not out.exists():
            todo[f"sb3 seed {s}"] = [py, "-m", "experiments.peer_sb3", "--seed", str(s), "--out", str(out)]
            todo[f"sb3 seed {s}"] += overrides(budget)
    walls: dict[str, float] = {}
    if not todo:
        return walls
    print(f"peer: {len(todo)} jobs into {sweep}, {jobs} at a time", file=sys.stderr, flush=True)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {
            pool.submit(_run, cmd, sweep / "logs" / f"{name.replace(' ', '_')}.log"): name for name, cmd in todo.items()
        }
        for done, future in enumerate(as_completed(futures), 1):
            name = futures[future]
            walls[name] = future.result()
            elapsed = time.perf_counter() - start
            print(
                f"  [{done}/{len(todo)}] {name}: {walls[name]:.0f} s (all {elapsed:.0f} s)", file=sys.stderr, flush=True
            )
    walls["all"] = time.perf_counter() - start
    return walls


def collect(seeds: int, budget: int, sweep: Path) -> list[dict[str, Any]]:
    rows = project_rows(sweep / "project", seeds)
    if rows is None:
        raise RuntimeError(f"the project side in {sweep / 'project'} is not finished")
    for r in rows:
        r["budget_env_steps"] = budget
    for s in range(seeds):
        r = json.loads((sweep / "sb3" / f"seed{s}.json").read_text())
        rows.append({key: r[key] for key in COLUMNS})
    return rows


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows({k: ("" if r[k] is None else r[k]) for k in COLUMNS} for r in rows)


def read_csv(path: Path) -> list[dict[str, Any]]:
    """runs.csv's rows, typed; a missing column or a bad value is one line naming the file."""
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: missing columns {', '.join(missing)}")
        raw = list(reader)
    rows = []
    ints = ("seed", "budget_env_steps", "env_steps", "learning_steps", "episodes", "final_greedy_segments")
    for i, r in enumerate(raw, 2):
        try:
            row: dict[str, Any] = {k: int(r[k]) for k in ints}
            for k in ("first_greedy_loop_env_step", "first_greedy_loop_learn_step"):
                row[k] = int(r[k]) if r[k] else None
            if r["final_greedy_completed"] not in ("True", "False"):
                raise ValueError(f"final_greedy_completed={r['final_greedy_completed']!r}")
            row["final_greedy_completed"] = r["final_greedy_completed"] == "True"
            row["wall_s"] = float(r["wall_s"])
        except ValueError as err:
            raise ValueError(f"{path} line {i}: {err}") from None
        if r["side"] not in SIDES:
            raise ValueError(f"{path} line {i}: side={r['side']!r}, allowed {', '.join(SIDES)}")
        rows.append({**row, "side": r["side"], "final_greedy_end": r["final_greedy_end"]})
    return rows


# ---------------------------------------------------------------------------------------------- statistics


def analyse(rows: list[dict[str, Any]], *, resamples: int = 10_000) -> dict[str, Any]:
    """The design's tests and the figures beside them, from runs.csv's rows."""
    from dqn_patrol.analysis.censored import km_median_ratio_tost, km_quantile, probability_of_improvement_ci
    from dqn_patrol.analysis.stats import fisher_exact, tost_proportions, wilson

    budgets = {r["budget_env_steps"] for r in rows}
    if len(budgets) != 1:
        raise ValueError(f"runs.csv holds several budgets ({sorted(budgets)}): one comparison has one")
    (budget,) = budgets
    arms: dict[str, Any] = {}
    for side in SIDES:
        rs = [r for r in rows if r["side"] == side]
        if len(rs) < 2:
            raise ValueError(f"runs.csv has {len(rs)} {side} runs: each side needs at least 2")
        first = [r["first_greedy_loop_env_step"] for r in rs]
        observed = np.array([f is not None for f in first])
        times = np.array([budget if f is None else f for f in first], dtype=float)
        done = int(sum(r["final_greedy_completed"] for r in rs))
        lost = sum(1 for r, o in zip(rs, observed, strict=True) if o and not r["final_greedy_completed"])
        arms[side] = {
            "n": len(rs),
            "completed": done,
            "completed_ci": wilson(done, len(rs)),
            "looped": int(observed.sum()),
            "lost": lost,  # a greedy loop within the budget, none at its end
            "times": times,
            "observed": observed,
            "quartiles": [km_quantile(times, observed, q) for q in (0.25, 0.5, 0.75)],
            "wall_s": float(sum(r["wall_s"] for r in rs)),
            "learning_steps": sorted({r["learning_steps"] for r in rs}),
        }
    p, s = arms["project"], arms["sb3"]
    completion = tost_proportions(p["completed"], p["n"], s["completed"], s["n"], COMPLETION_MARGIN, ALPHA)
    ratio = km_median_ratio_tost(
        (p["times"], p["observed"]), (s["times"], s["observed"]), RATIO_MARGIN, alpha=ALPHA, resamples=resamples
    )
    poi = probability_of_improvement_ci(p["times"], s["times"], resamples=resamples)
    return {
        "budget": budget,
        "arms": arms,
        "completion": completion,
        "ratio": ratio,
        "fisher_p": fisher_exact(p["completed"], p["n"], s["completed"], s["n"]),
        "poi": poi,
        "goal": completion.above_low and ratio.below_high,
    }


# ------------------------------------------------------------------------------------------------- report


def _steps(x: float | None) -> str:
    return "censored" if x is None else f"{x:,.0f}"


def _num(x: float, digits: int = 2) -> str:
    return "inf" if math.isinf(x) else ("undefined" if math.isnan(x) else f"{x:.{digits}f}")


def _p(p: float, resamples: int | None = None) -> str:
    """A p-value; a bootstrap p of 0 is below one resample's share."""
    return f"< {1 / resamples:.2g}" if resamples and p == 0 else f"{p:.3g}"


def _counts(xs: list[int]) -> str:
    return ", ".join(f"{x:,}" for x in xs)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _share(k: int, n: int, ci: tuple[float, float]) -> str:
    return f"{k}/{n} ({k / n:.0%}) [{ci[0]:.0%}, {ci[1]:.0%}]"


def _shortfall(a: dict[str, Any]) -> list[str]:
    """What the goal misses, measure by measure: by how much, and whether the estimate or only the interval."""
    from dqn_patrol.analysis.stats import seeds_for_noninferiority

    lines = []
    c, r = a["completion"], a["ratio"]
    if not c.above_low:
        gap = c.margin[0] - c.interval[0]
        where = (
            "the difference itself is past the margin: the project completes less often"
            if c.estimate <= c.margin[0]
            else "the difference itself is inside the margin, its interval is not: too few seeds for this spread"
        )
        p, q = a["arms"]["project"], a["arms"]["sb3"]
        need = seeds_for_noninferiority(p["completed"], p["n"], q["completed"], q["n"], -c.margin[0], alpha=c.alpha)
        if need is not None:
            where += f" (at the measured rates about {need} seeds a side would show it with power 0.8)"
        lines.append(
            f"- Final greedy completion: the interval's lower end {c.interval[0]:+.3f} is {gap:.3f} below the margin "
            f"{c.margin[0]:+.2f} (p = {c.p_low:.3g} for H0 d <= {c.margin[0]:+.2f}); {where}."
        )
    if not r.below_high:
        if math.isnan(r.estimate):
            where = "both medians are held by runs that never looped: the budget is too short to tell"
        elif r.estimate >= r.margin[1]:
            where = "the ratio itself is past the margin: the project takes longer to its first loop"
        else:
            where = "the ratio itself is inside the margin, its interval is not: too few seeds for this spread"
        lines.append(
            f"- Steps to the first greedy loop: the interval's upper end {_num(r.interval[1])} is past the margin "
            f"{r.margin[1]:g} (by a factor {_num(r.interval[1] / r.margin[1])}; p = {r.p_high:.3g} for H0 "
            f"r >= {r.margin[1]:g}); {where}."
        )
    return lines


def build_report(rows: list[dict[str, Any]], meta: dict[str, Any], *, resamples: int = 10_000) -> str:
    """report.md from runs.csv's rows and ``meta`` (``design``: the design's commit, ``cpu``, ``wall_s``, ``command``,
    ``versions``); every figure is computed here."""
    a = analyse(rows, resamples=resamples)
    arms, c, r = a["arms"], a["completion"], a["ratio"]
    p, s = arms["project"], arms["sb3"]
    names = {"project": "project (dqn_patrol)", "sb3": "SB3 DQN"}
    goal = "**met**" if a["goal"] else "**not met**"
    lines = [
        "# The project's DQN against Stable-Baselines3's on ring30 at mu = 0",
        "",
        f"Written by `{meta['command']}` from `runs.csv` ({len(rows)} runs); the comparison pre-registered in "
        f"`design.md` at commit {meta['design']} (settings, budget, measures, margins). Trained on "
        f"{meta['cpu']}; {meta['versions']}. Wall time: {meta['wall']}.",
        "",
        f"Budget: {a['budget']:,} env steps a run ({_counts(p['learning_steps'])} learning steps on the project's "
        f"side, {_counts(s['learning_steps'])} on SB3's). Final greedy loop: the greedy patrol "
        "with the last weights completes the loop (Wilson 95% interval). First greedy loop: env steps to the first "
        "greedy patrol that completes it, checked where the project's loop checks; runs without one are censored at "
        "the budget (Kaplan-Meier quartiles; censored: the quartile is held by runs that never looped).",
        "",
        "| side | runs | final greedy loop | a greedy loop within the budget | ... lost again by the end | "
        "env steps to the first loop: KM median | KM quartiles | wall s (sum of runs) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for side in SIDES:
        x = arms[side]
        q1, med, q3 = x["quartiles"]
        lines.append(
            f"| {names[side]} | {x['n']} | {_share(x['completed'], x['n'], x['completed_ci'])} | "
            f"{x['looped']}/{x['n']} | {x['lost']}/{x['looped']} | {_steps(med)} | {_steps(q1)}–{_steps(q3)} | "
            f"{x['wall_s']:,.0f} |"
        )
    lines += [
        "",
        f"## Equivalence tests (TOST, alpha = {ALPHA} each side: the {1 - 2 * ALPHA:.0%} interval inside the margin)",
        "",
        "| measure | project vs SB3 | 90% interval | margin | p (H0 below) | p (H0 above) | equivalent | "
        "project not worse by the margin |",
        "|---|---|---|---|---|---|---|---|",
        f"| final greedy completion, difference of shares (Newcombe) | {c.estimate:+.3f} | "
        f"[{c.interval[0]:+.3f}, {c.interval[1]:+.3f}] | ±{c.margin[1]:g} | {_p(c.p_low)} | {_p(c.p_high)} | "
        f"{_yes(c.equivalent)} | {_yes(c.above_low)} |",
        f"| env steps to the first loop, ratio of KM medians (bootstrap) | {_num(r.estimate)} | "
        f"[{_num(r.interval[0])}, {_num(r.interval[1])}] | [{r.margin[0]:g}, {r.margin[1]:g}] | "
        f"{_p(r.p_low, resamples)} | {_p(r.p_high, resamples)} | {_yes(r.equivalent)} | {_yes(r.below_high)} |",
        "",
        f"Goal, the project equivalent to SB3's DQN within the margins or better (completion difference shown above "
        f"{c.margin[0]:+g} and steps ratio shown below {r.margin[1]:g}): {goal}. Equivalent on both measures: "
        f"{'yes' if c.equivalent and r.equivalent else 'no'}.",
    ]
    short = _shortfall(a)
    if short:
        lines += ["", "Where the goal is missed:", "", *short]
    if p["lost"] or s["lost"]:
        lines += [
            "",
            f"Runs that had a greedy loop within the budget but not at its end: {p['lost']} of the project's "
            f"{p['looped']}, {s['lost']} of SB3's {s['looped']}: the final completion measures whether the greedy "
            "policy keeps the loop, not only whether it found it.",
        ]
    poi, poi_ci = a["poi"]
    ci = "" if poi_ci is None else f" [{poi_ci[0]:.2f}, {poi_ci[1]:.2f}]"
    lines += [
        "",
        "Beside the tests, no decision attached: Fisher's exact test of the two final completion rates, "
        f"p = {a['fisher_p']:.3g}; probability that a project run's first greedy loop comes before an SB3 run's "
        f"(censored runs at the budget, ties half) {poi:.2f}{ci} (stratified bootstrap, 95%).",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------- meta


def design_commit() -> str:
    """The commit that added design.md, and any later one that changed it (which the report then names)."""

    def log(*args: str) -> list[str]:
        out = subprocess.run(["git", "log", *args, "--", str(DESIGN)], cwd=ROOT, capture_output=True, text=True)
        return out.stdout.split()

    added = log("--diff-filter=A", "--format=%h")
    if not added:
        return "(design.md not committed)"
    later = [h for h in log("--format=%h") if h != added[-1]]
    return added[-1] + (f" (changed since in {', '.join(later)})" if later else "")


def cpu_name() -> str:
    return f"{cpu_model('unknown CPU')} ({os.cpu_count()} CPUs)"


def versions() -> str:
    import torch

    try:
        import stable_baselines3

        sb3 = stable_baselines3.__version__
    except ImportError:
        sb3 = "not installed"
    return f"torch {torch.__version__}, stable-baselines3 {sb3}"


def update_meta(path: Path, walls: dict[str, float], jobs: int) -> dict[str, Any]:
    """The runs' wall time across invocations (jobs run now added to those before), the CPU and versions."""
    meta: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {"jobs_wall_s": {}, "wall_s": 0.0}
    if walls:
        meta["jobs_wall_s"].update({k: v for k, v in walls.items() if k != "all"})
        meta["wall_s"] += walls["all"]
        meta.update(cpu=cpu_name(), versions=versions(), jobs=jobs)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(meta, indent=1))
    return meta


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.peer", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=SEEDS, help="seeds a side (the design: 20)")
    parser.add_argument("--budget", type=int, default=BUDGET, help="env steps a run (the design: 60000)")
    parser.add_argument("--jobs", type=int, default=2, help="processes at once (the project's batch counts as one)")
    parser.add_argument("--sweep", type=Path, default=None, help="default multirun/peer/seeds<S>_budget<B>")
    parser.add_argument("--out", type=Path, default=None, help="default experiments/peer for the design's runs")
    args = parser.parse_args(argv)
    if args.seeds < 2 or args.jobs < 1 or args.budget <= 200:
        print(
            "error: --seeds must be >= 2, --jobs >= 1 and --budget > 200 (learning starts after 200)", file=sys.stderr
        )
        sys.exit(2)
    try:
        import stable_baselines3  # noqa: F401 - only to refuse early
    except ImportError:
        print("error: stable-baselines3 is not installed: make peer installs it (the bench extra)", file=sys.stderr)
        sys.exit(2)
    sweep = args.sweep or SWEEP / f"seeds{args.seeds}_budget{args.budget}"
    full = args.seeds == SEEDS and args.budget == BUDGET
    out = args.out or (OUT if full else sweep / "report")
    try:
        walls = run(args.seeds, args.budget, sweep, args.jobs)
        meta = update_meta(sweep / "meta.json", walls, args.jobs)
        rows = collect(args.seeds, args.budget, sweep)
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    write_csv(rows, out / "runs.csv")
    jobs = meta["jobs_wall_s"]
    wall = (
        f"{meta['wall_s'] / 60:.1f} min for all runs, {meta['jobs']} processes at once (the project's batch of "
        f"{args.seeds} seeds {jobs.get('project', math.nan):.0f} s in one process; SB3's runs "
        f"{sum(v for k, v in jobs.items() if k.startswith('sb3')):.0f} s summed over {args.seeds} processes)"
    )
    command = "python -m experiments.peer" + ("" if full else f" --seeds {args.seeds} --budget {args.budget}")
    info = {"design": design_commit(), "cpu": meta["cpu"], "versions": meta["versions"], "wall": wall}
    text = build_report(read_csv(out / "runs.csv"), {**info, "command": command})
    (out / "report.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
