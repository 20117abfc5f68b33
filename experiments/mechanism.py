"""``python -m experiments.mechanism`` (``make mechanism``): why DQN loiters below the exact threshold.

The study pre-registered in ``experiments/mechanism/design.md`` (committed at DESIGN_COMMIT, before any of these
runs): dqn, double and nstep x r = mu / (1 - gamma) x gamma, 40 seeds a cell, each run to a budget that a pilot
on other seeds chose, with a greedy patrol every EVAL_PERIOD env steps. Per run it measures the final and the
best greedy patrol, the env steps to the first greedy loop, the error of the learned Q against the exact Q* (the
solver of :mod:`dqn_patrol.optimum`) on the go and loiter actions along the optimal route, and whether a failure
is a cycle on bonus cells; then it tests the design's five predictions.

Every stage is restartable: a finished run is read, not trained again. The runs go to
``multirun/mechanism/seeds<S>/``; the full study (40 seeds) writes its report (``mechanism.md``, ``runs.csv``,
``boundary.png``) to ``experiments/mechanism/``, a smaller one beside its sweep.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "mechanism"
SWEEP = ROOT / "multirun" / "mechanism"
DESIGN_COMMIT = "4f66413"  # the commit of design.md: the design and the predictions, before any run
ALGOS = ("dqn", "double", "nstep")
RATIOS = (0.0, 0.5, 0.7, 0.8, 0.9, 1.1)  # r = mu / (1 - gamma); the optimum stops reaching targets at r = 1
GAMMAS = (0.9, 0.95)
SEEDS = 40  # a cell (design.md's power table)
BUDGETS = (30000, 60000, 90000, 120000)  # the pilot's candidates, env steps
PILOT_SEED, PILOT_SEEDS, PILOT_NEEDED = 1000, 20, 18  # seeds 1000..1019; a budget needs 18 of 20 completing
EVAL_PERIOD = 2000  # env steps between greedy patrols
MARGIN = 0.25  # TOST's equivalence margin on a completion difference
ALPHA = 0.05


@dataclass(frozen=True)
class Job:
    """One batched training job: its dir name under the sweep, its overrides, its first seed and seed count."""

    name: str
    overrides: tuple[str, ...]
    first_seed: int
    seeds: int


def mu_of(r: float, gamma: float) -> float:
    """The constant bonus of ratio r at gamma, rounded so that the override reads as the number it is."""
    return round(r * (1.0 - gamma), 10)


def overrides(algo: str, r: float, gamma: float, budget: int, eval_period: int) -> tuple[str, ...]:
    return (
        "variant=dqn",
        f"algo={algo}",
        f"mu={mu_of(r, gamma):g}",
        f"agent.gamma={gamma}",
        f"train.max_env_steps={budget}",
        "train.stop_on_loop=false",
        f"train.eval_period={eval_period}",
        "train.keep_best=true",  # the best periodic patrol's result in metrics.json (measure 3)
        "train.max_episodes=100000000",  # no episode cap: a good policy ends an episode every ~6 steps
    )


def cell_name(algo: str, r: float, gamma: float) -> str:
    return f"{algo}_r{r:g}_gamma{gamma:g}"


def parse_cell(name: str) -> tuple[str, float, float]:
    """(algo, r, gamma) of a cell's name (:func:`cell_name`'s inverse)."""
    algo, r, gamma = name.split("_")
    return algo, float(r.removeprefix("r")), float(gamma.removeprefix("gamma"))


def train_job(job: Job, sweep: Path) -> tuple[str, float]:
    """Train (or read, if finished) one job's seeds in one batched run; its name and wall seconds."""
    import dqn_patrol

    t0 = time.perf_counter()
    args = [*job.overrides, f"seed={job.first_seed}", f"train.num_seeds={job.seeds}"]
    dqn_patrol.train(args, run_dir=sweep / job.name)
    return job.name, time.perf_counter() - t0


def train_all(jobs: list[Job], sweep: Path, workers: int) -> float:
    """Train the jobs, ``workers`` at a time (one per core); the wall seconds."""
    start = time.perf_counter()
    print(f"mechanism: {len(jobs)} jobs into {sweep}, {workers} at a time", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(train_job, job, sweep) for job in jobs]
        for done, future in enumerate(as_completed(futures), 1):
            name, seconds = future.result()
            elapsed = time.perf_counter() - start
            print(f"  [{done}/{len(jobs)}] {name}: {seconds:.0f} s ({elapsed:.0f} s)", file=sys.stderr, flush=True)
    return time.perf_counter() - start


def finished(jobs: list[Job], sweep: Path) -> bool:
    """Whether every seed of every job has written its metrics (the last file a finished run writes)."""
    return all((d / "metrics.json").is_file() for j in jobs for d in seed_dirs(sweep / j.name, j.first_seed, j.seeds))


def seed_dirs(run_dir: Path, first: int, seeds: int) -> list[Path]:
    """The run dirs of seeds first..first + seeds - 1 of a batch (the run dir itself for one seed)."""
    return [run_dir / f"seed{first + k}" for k in range(seeds)] if seeds > 1 else [run_dir]


# ------------------------------------------------------------------------------------------------- the pilot


@dataclass(frozen=True)
class Pilot:
    """The budget of one gamma: the pilot's completions at each candidate, the budget chosen and the check."""

    gamma: float
    completed: dict[int, int]  # candidate budget -> pilot seeds whose greedy patrol there completed the loop
    budget: int
    reached: bool  # some candidate had PILOT_NEEDED completions
    check: str  # how the stop-there-or-go-on assumption was checked


def pilot_job(gamma: float, seeds: int, budgets: tuple[int, ...], eval_period: int) -> Job:
    return Job(f"pilot_gamma{gamma:g}", overrides("dqn", 0.0, gamma, budgets[-1], eval_period), PILOT_SEED, seeds)


def check_job(gamma: float, budget: int, eval_period: int) -> Job:
    """Two pilot seeds trained to ``budget`` only: their network there must be the long pilot run's."""
    return Job(f"check_gamma{gamma:g}_b{budget}", overrides("dqn", 0.0, gamma, budget, eval_period), PILOT_SEED, 2)


def eval_curve(seed_dir: Path, tag: str) -> dict[int, float]:
    from dqn_patrol.analysis.curves import scalar_curves

    return scalar_curves(seed_dir, tag).get(tag, {})


def pilot_completions(run_dir: Path, seeds: int, budgets: tuple[int, ...]) -> dict[int, int]:
    """Per candidate budget, the pilot seeds whose periodic greedy patrol at that env step completed the loop."""
    curves = [eval_curve(d, "eval/completed") for d in seed_dirs(run_dir, PILOT_SEED, seeds)]
    for d, c in zip(seed_dirs(run_dir, PILOT_SEED, seeds), curves, strict=True):
        missing = [b for b in budgets if b not in c]
        if missing:
            raise SystemExit(
                f"error: {d}: no greedy patrol at env steps {missing} (train.eval_period must divide them)"
            )
    return {b: int(sum(c[b] for c in curves)) for b in budgets}


def same_network(pilot_dir: Path, check_dir: Path, seeds: int, budget: int) -> bool:
    """Whether the check run (stopped at ``budget``) has the long pilot run's losses up to there, bit for bit, and
    its final greedy patrol is the pilot's periodic one at ``budget``."""
    for k in range(2):
        long_dir, short_dir = seed_dirs(pilot_dir, PILOT_SEED, seeds)[k], seed_dirs(check_dir, PILOT_SEED, 2)[k]
        short = np.load(short_dir / "losses.npy")
        if not np.array_equal(np.load(long_dir / "losses.npy")[: len(short)], short):
            return False
        from dqn_patrol.analysis.curves import scalar_curves

        m = json.loads((short_dir / "metrics.json").read_text())
        evals = scalar_curves(long_dir, "eval/")  # the event files read once for both tags
        if evals.get("eval/completed", {}).get(budget) != float(m["greedy_loop_completed"]):
            return False
        if evals.get("eval/segments_reached", {}).get(budget) != float(m["greedy_segments_reached"]):
            return False
    return True


def choose_budgets(
    sweep: Path, pilot_seeds: int, budgets: tuple[int, ...], eval_period: int, needed: int, workers: int
) -> list[Pilot]:
    """The design's pilot rule, per gamma: the smallest candidate at which ``needed`` pilot runs complete."""
    train_all([pilot_job(g, pilot_seeds, budgets, eval_period) for g in GAMMAS], sweep, workers)
    pilots = []
    checks = []
    for gamma in GAMMAS:
        done = pilot_completions(sweep / pilot_job(gamma, pilot_seeds, budgets, eval_period).name, pilot_seeds, budgets)
        ok = [b for b in budgets if done[b] >= needed]
        pilots.append((gamma, done, ok[0] if ok else budgets[-1], bool(ok)))
        if ok and ok[0] != budgets[-1]:
            checks.append(check_job(gamma, ok[0], eval_period))
    train_all(checks, sweep, workers)
    out = []
    for gamma, done, budget, reached in pilots:
        if budget == budgets[-1]:
            check = "none needed: the budget is the pilot run's own length"
        elif same_network(sweep / pilot_job(gamma, pilot_seeds, budgets, eval_period).name,
                          sweep / check_job(gamma, budget, eval_period).name, pilot_seeds, budget):  # fmt: skip
            check = (
                f"seeds {PILOT_SEED} and {PILOT_SEED + 1} trained to {budget:,} only: their losses equal the long "
                "run's up to there, bit for bit, and their final greedy patrols its patrols there"
            )
        else:  # the design's fallback: one pilot run per candidate budget, read at its own end
            done, budget, reached = fallback(sweep, gamma, pilot_seeds, budgets, eval_period, needed, workers)
            check = (
                "a run stopped at a budget differed from the long run there, so the design's fallback: one pilot "
                "run per candidate budget, its final greedy patrols counted"
            )
        out.append(Pilot(gamma, done, budget, reached, check))
    return out


def fallback(
    sweep: Path, gamma: float, seeds: int, budgets: tuple[int, ...], eval_period: int, needed: int, workers: int
) -> tuple[dict[int, int], int, bool]:
    """The pilot rule on one run per candidate budget: completions of the final greedy patrols, the budget chosen
    and whether some candidate had ``needed`` of them (the longest candidate is the long run itself)."""
    jobs = {
        b: Job(f"pilot_gamma{gamma:g}_b{b}", overrides("dqn", 0.0, gamma, b, eval_period), PILOT_SEED, seeds)
        for b in budgets[:-1]
    }
    train_all(list(jobs.values()), sweep, workers)
    done = {
        b: sum(
            bool(json.loads((d / "metrics.json").read_text())["greedy_loop_completed"])
            for d in seed_dirs(sweep / job.name, PILOT_SEED, seeds)
        )
        for b, job in jobs.items()
    }
    long_run = sweep / pilot_job(gamma, seeds, budgets, eval_period).name
    done[budgets[-1]] = pilot_completions(long_run, seeds, budgets[-1:])[budgets[-1]]
    ok = [b for b in budgets if done[b] >= needed]
    return done, ok[0] if ok else budgets[-1], bool(ok)


# ------------------------------------------------------------------------------------------------- the cells


def cell_jobs(budget_of: dict[float, int], seeds: int, eval_period: int) -> list[Job]:
    return [
        Job(cell_name(a, r, g), overrides(a, r, g, budget_of[g], eval_period), 0, seeds)
        for g in GAMMAS
        for a in ALGOS
        for r in RATIOS
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.mechanism", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=SEEDS, help="seeds a cell")
    parser.add_argument("--pilot-seeds", type=int, default=PILOT_SEEDS)
    parser.add_argument("--budgets", default=",".join(map(str, BUDGETS)), help="the pilot's candidates, env steps")
    parser.add_argument("--eval-period", type=int, default=EVAL_PERIOD)
    parser.add_argument("--jobs", type=int, default=2, help="jobs trained at once (one per core)")
    parser.add_argument("--sweep", type=Path, default=None, help="default multirun/mechanism/seeds<S>")
    parser.add_argument("--out", type=Path, default=None, help="default experiments/mechanism for the full study")
    parser.add_argument("--pilot-needed", type=int, default=None, help="default 18 of 20, else 90%% of the seeds")
    parser.add_argument("--train-only", action="store_true", help="train, then stop before the measures")
    args = parser.parse_args(argv)
    try:
        budgets = tuple(sorted(int(b) for b in args.budgets.split(",")))
    except ValueError:
        budgets = ()
    if args.seeds < 1 or args.pilot_seeds < 2 or args.jobs < 1 or not budgets or args.eval_period < 1:
        print("error: --seeds, --jobs, --eval-period >= 1, --pilot-seeds >= 2, --budgets integers", file=sys.stderr)
        sys.exit(2)
    if any(b % args.eval_period for b in budgets):
        print(f"error: --eval-period {args.eval_period} must divide every budget of {budgets}", file=sys.stderr)
        sys.exit(2)
    needed = args.pilot_needed
    if needed is None:
        needed = PILOT_NEEDED if args.pilot_seeds == PILOT_SEEDS else int(np.ceil(0.9 * args.pilot_seeds))
    design = (args.seeds, args.pilot_seeds, needed, budgets, args.eval_period)
    full = design == (SEEDS, PILOT_SEEDS, PILOT_NEEDED, BUDGETS, EVAL_PERIOD)
    # Only the pre-registered study writes experiments/mechanism/; any other setting gets a sweep of its own.
    name = "-".join(map(str, budgets))
    smaller = f"seeds{args.seeds}_pilot{args.pilot_seeds}-{needed}_budgets{name}_eval{args.eval_period}"
    sweep = args.sweep or SWEEP / (f"seeds{SEEDS}" if full else smaller)
    out = args.out or (OUT if full else sweep / "report")
    t0 = time.perf_counter()
    fresh = not finished([pilot_job(g, args.pilot_seeds, budgets, args.eval_period) for g in GAMMAS], sweep)
    try:
        pilots = choose_budgets(sweep, args.pilot_seeds, budgets, args.eval_period, needed, args.jobs)
        for p in pilots:
            print(f"pilot gamma {p.gamma}: completions {p.completed} -> budget {p.budget}", file=sys.stderr, flush=True)
        jobs = cell_jobs({p.gamma: p.budget for p in pilots}, args.seeds, args.eval_period)
        fresh = fresh or not finished(jobs, sweep)
        train_all(jobs, sweep, args.jobs)
    finally:  # the seconds of each invocation that trained, an interrupted one's too: a restarted study's add up
        if fresh:
            walls = sweep / "wall.json"
            runs = json.loads(walls.read_text()) if walls.is_file() else []
            walls.write_text(json.dumps([*runs, round(time.perf_counter() - t0, 1)]))
    if args.train_only:
        return
    from experiments.mechanism_report import report

    report(pilots, jobs, sweep, out, needed, args.jobs)


if __name__ == "__main__":
    main()
