"""``python -m experiments.classic`` (``make classic``): the DQN on classic control against published figures.

Every preset of ``conf/zoo/`` (RL Zoo's tuned DQN settings, one Gymnasium env each) x every algo (dqn,
rainbow_lite, rainbow) is a cell; a cell trains ``--seeds`` seeds (0..S-1) in one batched job, two cells at a
time (one per CPU), into ``outputs/classic/seeds<S>/<preset>/<algo>``. A finished cell is reported, not trained
again, so an interrupted run continues where it stopped. Each seed's run evaluates its greedy policy every
``train.eval_period`` env steps, keeps the best weights, and scores the final and the best weights on 100 greedy
episodes (RL Zoo evaluates one final run deterministically; the best weights are Henderson et al.'s point).

The report (``classic.md``, ``curves.png``) covers every cell (those not run yet are named) and goes to
``experiments/classic/`` at 20 seeds, else beside its runs. Beside it go its records, what it read from the runs:
``runs.csv`` (per seed), ``curves.csv`` (the periodic evaluations) and ``cells.csv`` (wall, resumed, machine).
A cell whose runs are not all there is reported from its records, so the report outlives ``outputs/`` (not
committed) and training one cell again replaces that cell's records alone. Per cell: the IQM of the best
and of the final score with 95% stratified-bootstrap intervals (Agarwal et al. 2021), the median, and the share
of seeds reaching the env's solved threshold (Gymnasium's ``reward_threshold``), beside RL Zoo's and CleanRL's
published figures (``experiments/classic/peers.csv``, each with its source).

algo=rainbow explores by its noisy layers only and learns C51's cross-entropy: its cells set
``agent.exploration_fraction=null agent.loss=mse`` over the preset's epsilon schedule and Huber loss.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import os
import platform
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.machine import cpu_model

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "classic"
RUNS = ROOT / "outputs" / "classic"
PRESETS = ("cartpole", "acrobot", "mountaincar", "lunarlander")
ALGOS = ("dqn", "rainbow_lite", "rainbow")
SEEDS = 20
ALGO_OVERRIDES = {"rainbow": ["agent.exploration_fraction=null", "agent.loss=mse"]}


@dataclass(frozen=True)
class Cell:
    preset: str
    algo: str

    def overrides(self, seeds: int) -> list[str]:
        over = [f"zoo={self.preset}", f"algo={self.algo}", *ALGO_OVERRIDES.get(self.algo, [])]
        return [*over, f"train.num_seeds={seeds}", "train.progress=false"]

    def run_dir(self, runs: Path) -> Path:
        return runs / self.preset / self.algo

    def seed_dir(self, runs: Path, seed: int, seeds: int) -> Path:
        """Seed ``seed``'s run dir: the cell's own with one seed, else its ``seed<s>`` (a batch's layout)."""
        return self.run_dir(runs) if seeds == 1 else self.run_dir(runs) / f"seed{seed}"


def train_cell(cell: Cell, seeds: int, runs: Path) -> tuple[Cell, int, float, str]:
    """Train (or report) one cell in its own process: (cell, exit status, wall seconds, last stderr line)."""
    run_dir = cell.run_dir(runs)
    cmd = [sys.executable, "-m", "dqn_patrol.train", *cell.overrides(seeds), f"hydra.run.dir={run_dir}"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    last = (proc.stderr.strip().splitlines() or [""])[-1]
    return cell, proc.returncode, wall, last


def cell_finished(cell: Cell, seeds: int, runs: Path) -> bool:
    return all((cell.seed_dir(runs, s, seeds) / "metrics.json").is_file() for s in range(seeds))


def run_cells(cells: list[Cell], seeds: int, runs: Path, jobs: int) -> dict[str, float]:
    """Train the cells not finished yet, ``jobs`` at a time; each trained cell's wall seconds (``timing.json``)."""
    from dqn_patrol.analysis.aggregate import atomic_bytes

    runs.mkdir(parents=True, exist_ok=True)
    timing_path = runs / "timing.json"
    timing: dict[str, float] = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    todo = [c for c in cells if not cell_finished(c, seeds, runs)]
    for c in cells:
        if c not in todo:
            print(f"{c.preset}/{c.algo}: finished before, reported", flush=True)
    failed = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:  # each cell is its own process; threads only wait
        for cell, rc, wall, last in pool.map(lambda c: train_cell(c, seeds, runs), todo):
            key = f"{cell.preset}/{cell.algo}"
            print(f"{key}: {'done' if rc == 0 else f'FAILED ({last})'} in {wall:.0f} s", flush=True)
            if rc == 0:  # read again: another runner on the same dir may have added its cells
                timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
                timing[key] = timing.get(key, 0.0) + wall
                atomic_bytes(timing_path, json.dumps(timing, indent=2, sort_keys=True).encode())
            else:
                failed.append(key)
    if failed:
        raise SystemExit(f"error: cells failed: {', '.join(failed)} (rerun to retry them)")
    return timing


# ---------------------------------------------------------------------------------------------- the report


def read_runs(cells: list[Cell], seeds: int, runs: Path) -> list[dict[str, Any]]:
    rows = []
    for cell in cells:
        for s in range(seeds):
            path = cell.seed_dir(runs, s, seeds) / "metrics.json"
            if path.is_file():
                m = json.loads(path.read_text())
                rows.append({"preset": cell.preset, "algo": cell.algo, **m})
    return rows


@dataclass
class Results:
    """What the report reads: per-seed rows, each finished cell's per-seed evaluation curves and its runner's
    wall (None: none on record), whether it was resumed and the machine it ran on. From the runs dir where a
    cell has all its seeds there, else from the records an earlier report wrote (``runs.csv``, ``curves.csv``,
    ``cells.csv``)."""

    rows: list[dict[str, Any]]
    curves: dict[Cell, list[dict[int, float]]]
    walls: dict[Cell, tuple[float | None, bool, str]]


RUN_COLUMNS = (
    "preset",
    "algo",
    "env_id",
    "seed",
    "final_score",
    "final_score_std",
    "best_score",
    "best_score_std",
    "best_eval_score",
    "best_eval_env_step",
    "env_steps",
    "total_training_steps",
    "episodes",
    "final_loss",
    "operation_time_s",
)


INT_COLUMNS = {"seed", "best_eval_env_step", "env_steps", "total_training_steps", "episodes", "env_step"}
TEXT_COLUMNS = {"preset", "algo", "env_id", "machine"}
CURVE_COLUMNS = ("preset", "algo", "seed", "env_step", "eval_return")
CELL_COLUMNS = ("preset", "algo", "wall_s", "resumed", "machine")


def write_csv(rows: list[dict[str, Any]], path: Path, columns: tuple[str, ...] = RUN_COLUMNS) -> None:
    from dqn_patrol.analysis.aggregate import atomic_bytes

    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_bytes(path, text.getvalue().encode())


def _value(column: str, text: str) -> Any:
    if column in TEXT_COLUMNS:
        return text
    if column == "resumed":
        if text not in ("True", "False"):
            raise ValueError(f"True or False, not {text!r}")
        return text == "True"
    if text == "":
        return None
    try:
        return int(text) if column in INT_COLUMNS else float(text)
    except ValueError:
        raise ValueError(f"{'an integer' if column in INT_COLUMNS else 'a number'}, not {text!r}") from None


def read_csv(path: Path, columns: tuple[str, ...]) -> list[dict[str, Any]]:
    """A record file's rows with their types; a bad one is one line naming the file, the line and what it must
    hold."""
    if not path.is_file():
        return []
    rows = []
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or list(reader.fieldnames) != list(columns):
                raise ValueError(f"its header must be {','.join(columns)}")
            for r in reader:
                if None in r or None in r.values():
                    raise ValueError(f"line {reader.line_num}: {len(columns)} fields expected")
                row = {}
                for c in columns:
                    try:
                        row[c] = _value(c, r[c])
                    except ValueError as err:
                        raise ValueError(f"line {reader.line_num}: {c} must be {err}") from None
                rows.append(row)
    except (ValueError, csv.Error, UnicodeDecodeError) as err:
        raise SystemExit(
            f"error: {path}: {err} (a record the report writes: restore it with git checkout, or delete it)"
        ) from None
    return rows


@dataclass
class Records:
    """What earlier reports kept of their runs (``runs.csv``, ``curves.csv``, ``cells.csv`` in the report's dir)."""

    out: Path
    rows: list[dict[str, Any]]
    curves: list[dict[str, Any]]
    cells: dict[Cell, tuple[float | None, bool, str]]

    @classmethod
    def read(cls, out: Path) -> Records:
        cells = read_csv(out / "cells.csv", CELL_COLUMNS)
        return cls(
            out,
            read_csv(out / "runs.csv", RUN_COLUMNS),
            read_csv(out / "curves.csv", CURVE_COLUMNS),
            {Cell(r["preset"], r["algo"]): (r["wall_s"], r["resumed"], r["machine"]) for r in cells},
        )

    def of(self, cell: Cell, seeds: int) -> list[dict[str, Any]]:
        """The cell's recorded rows, by seed; records that are not seeds of 0..seeds-1, each once, are refused."""
        mine = sorted(
            (r for r in self.rows if (r["preset"], r["algo"]) == (cell.preset, cell.algo)), key=lambda r: r["seed"]
        )
        got = [r["seed"] for r in mine]
        if len(set(got)) < len(got) or not set(got) <= set(range(seeds)):
            raise SystemExit(
                f"error: {self.out / 'runs.csv'}: {cell.preset}/{cell.algo} has seeds {got}, not seeds of"
                f" 0..{seeds - 1} each once (a record the report writes: restore it with git checkout, or delete it)"
            )
        return mine

    def curves_of(self, cell: Cell, seeds: int) -> list[dict[int, float]] | None:
        """Each seed's recorded evaluations, or None unless every seed has some."""
        points = [r for r in self.curves if (r["preset"], r["algo"]) == (cell.preset, cell.algo)]
        curves = [{r["env_step"]: r["eval_return"] for r in points if r["seed"] == s} for s in range(seeds)]
        return curves if all(curves) else None


def this_machine() -> str:
    """The machine this process runs on, recorded for a cell whose runs it reads (where they trained, unless the
    runs dir was copied from another)."""
    return f"{cpu_model(platform.processor() or platform.machine())}, {os.cpu_count()} CPUs"


def _projected(row: dict[str, Any]) -> dict[str, Any]:
    return {c: row.get(c) for c in RUN_COLUMNS}


def gather(cells: list[Cell], seeds: int, runs: Path, records: Records, timing: dict[str, float]) -> Results:
    """Each cell from its runs where all its seeds are there, else from its records where they hold every seed,
    else the seeds it has (a cell part-way, from its runs or its records). Records keep a cell whose runs are
    gone (``outputs/`` is not committed), and a cell part-way on disk does not replace its complete records."""
    disk = read_runs(cells, seeds, runs)
    res = Results([], {}, {})
    for cell in cells:
        mine = [r for r in disk if (r["preset"], r["algo"]) == (cell.preset, cell.algo)]
        theirs = records.of(cell, seeds)
        if cell_finished(cell, seeds, runs):
            res.rows += mine
            curves = [eval_curve(cell.seed_dir(runs, s, seeds)) for s in range(seeds)]
            if all(curves):
                res.curves[cell] = curves
            key = f"{cell.preset}/{cell.algo}"
            same = cell in records.cells and [_projected(r) for r in mine] == theirs
            res.walls[cell] = (  # the same runs as recorded: keep what was recorded of them
                records.cells[cell]
                if same and key not in timing
                else (timing.get(key), resumed(cell, runs), this_machine())
            )
        elif len(theirs) == seeds:
            res.rows += theirs
            if (kept := records.curves_of(cell, seeds)) is not None:
                res.curves[cell] = kept
            res.walls[cell] = records.cells.get(cell, (None, False, "unknown"))
        else:
            res.rows += mine if len(mine) >= len(theirs) else theirs
    return res


def write_records(res: Results, out: Path) -> None:
    write_csv(res.rows, out / "runs.csv")
    points = [
        {"preset": c.preset, "algo": c.algo, "seed": s, "env_step": x, "eval_return": v}
        for c, curves in res.curves.items()
        for s, curve in enumerate(curves)
        for x, v in sorted(curve.items())
    ]
    write_csv(points, out / "curves.csv", CURVE_COLUMNS)
    walls = [
        {"preset": c.preset, "algo": c.algo, "wall_s": "" if w is None else w, "resumed": r, "machine": m}
        for c, (w, r, m) in res.walls.items()
    ]
    write_csv(walls, out / "cells.csv", CELL_COLUMNS)


def read_peers(path: Path = OUT / "peers.csv") -> dict[str, dict[str, Any]]:
    """RL Zoo's and CleanRL's published figures per env id (``peers.csv``: each with its source)."""
    with path.open() as f:
        return {row["env_id"]: row for row in csv.DictReader(f)}


PARTS = {  # conf/algo's switches, as the goal's reason names them
    "double": "Double DQN",
    "dueling": "dueling heads",
    "n_step": "{}-step returns",
    "prioritized": "prioritized replay",
    "distributional": "C51",
    "noisy": "NoisyNet",
}


def first_top_kept(runs: list[dict[str, Any]], final: dict[str, Any]) -> str:
    """Why the final weights can reach a figure the best ones miss: train.keep_best keeps the first evaluation at
    the top score (a later one must beat it), so where the evaluations saturate, the earliest such weights are kept."""
    top = max(r["best_eval_score"] for r in runs)
    at_top = [r["best_eval_env_step"] for r in runs if r["best_eval_score"] == top]
    return (
        f"; the final weights' interval [{final['ci'][0]:.1f}, {final['ci'][1]:.1f}] does reach it: "
        f"the best weights are the first evaluation at the top score {top:g} in {len(at_top)}/{len(runs)} seeds "
        f"(env steps {min(at_top):,} to {max(at_top):,}; a later evaluation must beat it to be kept)"
    )


def is_on(value: Any) -> bool:
    """A switch that is set: True, a method's name, or an n-step length above one (1 is plain DQN's target)."""
    return value is True or isinstance(value, str) or (type(value) is int and value > 1)


def why_missed(algo: str) -> str:
    """What is known of a missed goal: RL Zoo tuned its settings for DQN; another algo's parts run on them untuned."""
    if algo == "dqn":
        return "not explained here: these are RL Zoo's settings for this very algorithm"
    from omegaconf import OmegaConf

    agent = OmegaConf.load(ROOT / "conf" / "algo" / f"{algo}.yaml").agent
    on = [PARTS[k].format(agent[k]) for k in PARTS if is_on(agent.get(k))]
    return (
        f"RL Zoo tuned these settings for DQN; {algo} adds {', '.join(on)} on them untuned; which part costs "
        "the gap is not measured here"
    )


def on_other(peer: dict[str, Any], env_id: str) -> str:
    """`` (on LunarLander-v2)`` where RL Zoo's figure is for another version of the env than the one trained."""
    theirs = peer.get("rl_zoo_env_id") or env_id
    return "" if theirs == env_id else f" (on {theirs})"


def solved_threshold(env_id: str) -> float | None:
    import gymnasium

    return gymnasium.spec(env_id).reward_threshold


def eval_curve(run_dir: Path) -> dict[int, float]:
    """A seed's periodic greedy evaluations (TensorBoard's eval/return), env step -> mean return."""
    from dqn_patrol.analysis.curves import scalar_curves

    return scalar_curves(run_dir, "eval/return").get("eval/return", {})


def summarise(values: list[float], threshold: float | None) -> dict[str, Any]:
    from dqn_patrol.analysis.stats import iqm, stratified_bootstrap_ci

    x = np.asarray(values, dtype=float)
    point, ci = stratified_bootstrap_ci([x], iqm)
    solved = int((x >= threshold).sum()) if threshold is not None else None
    return {"n": len(x), "iqm": point, "ci": ci, "median": float(np.median(x)), "solved": solved}


def _fmt(s: dict[str, Any]) -> str:
    ci = f" [{s['ci'][0]:.1f}, {s['ci'][1]:.1f}]" if s["ci"] else " (one seed: no interval)"
    return f"{s['iqm']:.1f}{ci}"


def report(cells: list[Cell], seeds: int, runs: Path, out: Path, timing: dict[str, float]) -> str:
    """``classic.md``, ``curves.png`` and the records (``runs.csv``, ``curves.csv``, ``cells.csv``) in ``out``,
    from the runs and ``out``'s records; returns the markdown."""
    from dqn_patrol.analysis.aggregate import atomic_bytes
    from dqn_patrol.analysis.figures import save_figure

    out.mkdir(parents=True, exist_ok=True)
    res = gather(cells, seeds, runs, Records.read(out), timing)
    rows = res.rows
    peers = read_peers()
    presets = [p for p in dict.fromkeys(c.preset for c in cells)]
    machine = "; ".join(dict.fromkeys(m for _, _, m in res.walls.values())) or this_machine()
    lines = [
        "# The DQN on classic control, beside RL Zoo and CleanRL",
        "",
        "Generated by `python -m experiments.classic` (`make classic`) from its runs, else from the records",
        "beside this file (`runs.csv`, `curves.csv`, `cells.csv`: what it read from the runs); do not edit by hand.",
        f"Seeds per cell: {seeds}. Machine: {machine}.",
        "",
        "Each cell is one `conf/zoo/` preset (RL Zoo's tuned DQN settings, SB3's meaning) with one algo. Per seed:",
        "the final weights and the best evaluated weights (periodic greedy evaluation, `train.keep_best`), each",
        "scored on 100 greedy episodes from fixed reset seeds (other episodes than those that chose the best).",
        "IQM with its 95% stratified-bootstrap interval over seeds; solved: seeds whose score reaches Gymnasium's",
        "`reward_threshold`. RL Zoo's figure is one run evaluated deterministically; CleanRL's is the mean",
        "episodic return of 3 seeds at 500k env steps (another budget and network). Goal: the best score's IQM",
        "interval reaches RL Zoo's figure (its upper end at or above it).",
        "",
    ]
    goal_lines = []
    for preset in presets:
        done = [
            c for c in cells if c.preset == preset and any(r["preset"] == preset and r["algo"] == c.algo for r in rows)
        ]
        if not done:
            continue
        env_id = next(r["env_id"] for r in rows if r["preset"] == preset)
        peer = peers.get(env_id, {})
        threshold = solved_threshold(env_id)
        lines += [
            f"## {env_id} (`zoo={preset}`)",
            "",
            f"RL Zoo{on_other(peer, env_id)}: {peer.get('rl_zoo', 'n/a')} at {peer.get('rl_zoo_steps', 'n/a')} env "
            "steps; "
            f"CleanRL dqn.py: {peer.get('cleanrl') or 'no published figure'}. Solved at {threshold}.",
            "",
            "| algo | seeds | best score IQM [95% CI] | median | solved | final score IQM [95% CI] | median | solved |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for cell in done:
            mine = [r for r in rows if r["preset"] == preset and r["algo"] == cell.algo]
            best = summarise([r["best_score"] for r in mine], threshold)
            final = summarise([r["final_score"] for r in mine], threshold)
            lines.append(
                f"| {cell.algo} | {best['n']} | {_fmt(best)} | {best['median']:.1f} | {best['solved']}/{best['n']} "
                f"| {_fmt(final)} | {final['median']:.1f} | {final['solved']}/{final['n']} |"
            )
            zoo = float(peer["rl_zoo"]) if peer.get("rl_zoo") else None
            if zoo is not None and best["ci"]:
                met = best["ci"][1] >= zoo
                gap = "" if met else f", short by {zoo - best['ci'][1]:.1f} ({why_missed(cell.algo)})"
                if not met and final["ci"] and final["ci"][1] >= zoo:
                    gap += first_top_kept(mine, final)
                goal_lines.append(
                    f"- {env_id}, {cell.algo}: best IQM interval [{best['ci'][0]:.1f}, {best['ci'][1]:.1f}] "
                    f"against RL Zoo's {zoo:g}: {'met' if met else 'missed'}{gap}"
                )
        lines.append("")
    missing = [
        f"{c.preset}/{c.algo}" for c in cells if not any(r["preset"] == c.preset and r["algo"] == c.algo for r in rows)
    ]
    lines += ["## Goal", "", *(goal_lines or ["- no cell with an interval yet"]), ""]
    if missing:
        lines += [f"Not run yet: {', '.join(missing)}.", ""]
    lines += time_section(cells, seeds, res)
    fig = curves_figure(res, presets)
    lines += ["![learning curves](curves.png)", ""] if fig is not None else []
    if lost := [f"{c.preset}/{c.algo}" for c in cells if c in res.walls and c not in res.curves]:
        why = (
            f"Learning curves not drawn: {', '.join(lost)}: not every seed has periodic evaluations in its runs or"
            " records (the records kept none before `curves.csv`, whose cells' runs are gone); training such a"
            " cell again draws it."
        )
        lines += [*textwrap.wrap(why, 110), ""]
    text = "\n".join(lines)
    if fig is not None:
        save_figure(fig, out / "curves.png")
    else:
        (out / "curves.png").unlink(missing_ok=True)  # no figure of other runs beside this report
    write_records(res, out)
    atomic_bytes(out / "classic.md", text.encode())
    return text


TARGET_MIN = 20.0  # the whole of make classic, on this 2-CPU machine
AT_ONCE = 2  # cells at a time, one per CPU (the runner's default --jobs)


@functools.cache
def preset_file(preset: str) -> Any:
    """The settings ``conf/zoo/<preset>.yaml`` sets (every preset sets those the time section reads)."""
    from omegaconf import OmegaConf

    return OmegaConf.load(ROOT / "conf" / "zoo" / f"{preset}.yaml")


def learning_steps(preset: str) -> int:
    """A cell's batched learning steps, from its preset alone: the loop learns at every env step past
    ``learn_start`` that ``learn_every`` divides, ``gradient_steps`` times (one stacked update for all seeds)."""
    c = preset_file(preset)
    a, t = c.agent, c.train
    return int((t.max_env_steps // a.learn_every - a.learn_start // a.learn_every) * a.gradient_steps)


def resumed(cell: Cell, runs: Path) -> bool:
    """Whether the cell's training was continued from a checkpoint (its runner's wall then misses the earlier part)."""
    log = cell.run_dir(runs) / "train.log"
    return log.is_file() and "] resuming " in log.read_text()


def time_section(cells: list[Cell], seeds: int, res: Results) -> list[str]:
    """Each trained cell's training seconds and its time per learning step, against the 20-minute target."""
    lines = [
        "## Time",
        "",
        f"Target: the whole of `make classic` ({len(PRESETS) * len(ALGOS)} cells, {SEEDS} seeds each) within "
        f"{TARGET_MIN:g} min on this machine.",
        "Training s: the cell's training loop (its seeds' charged seconds summed: every session of a resumed cell,",
        "the periodic evaluations included, the final 2 x 100 scoring episodes not); wall s: the runner's, start-up",
        "and scoring included, for a cell trained in one go. Both are measured on a shared machine, at times beside",
        "other jobs: they are what the cells took, not the least they could take.",
        "",
        "| cell | learning steps | training s | ms per learning step | wall s |",
        "|---|---|---|---|---|",
    ]
    trained: dict[Cell, float] = {}  # training seconds of each cell with all its seeds
    rates: dict[str, list[float]] = {}  # seconds per learning step, by algo: a cell not run yet is projected at it
    for cell in cells:
        mine = [r for r in res.rows if r["preset"] == cell.preset and r["algo"] == cell.algo]
        if cell not in res.walls:  # not all its seeds yet
            continue
        key, steps = f"{cell.preset}/{cell.algo}", learning_steps(cell.preset)
        trained[cell] = sum(float(r["operation_time_s"]) for r in mine)
        rates.setdefault(cell.algo, []).append(trained[cell] / steps)
        seconds, was_resumed, _ = res.walls[cell]
        wall = "n/a (resumed)" if was_resumed else "n/a" if seconds is None else f"{seconds:.0f}"
        lines.append(f"| {key} | {steps:,} | {trained[cell]:.0f} | {trained[cell] / steps * 1e3:.0f} | {wall} |")
    if not trained:
        return [*lines, "", "No cell trained yet.", ""]
    so_far = sum(trained.values()) / AT_ONCE / 60
    every = [r for rs in rates.values() for r in rs]
    left = [c for c in cells if c not in trained]
    projected = (
        so_far + sum(learning_steps(c.preset) * np.median(rates.get(c.algo, every)) for c in left) / 60 / AT_ONCE
    )
    total_steps = sum(learning_steps(c.preset) for c in cells)
    fastest = min(every) * total_steps / AT_ONCE / 60
    widths = " or ".join(sorted({str(list(preset_file(c.preset).agent.hidden)) for c in cells}))
    if not (seeds == SEEDS and {Cell(p, a) for p in PRESETS for a in ALGOS} <= set(cells)):
        verdict = "not decided here (it is for the whole of make classic)"
    elif so_far > TARGET_MIN:  # measured: the cells trained already took longer
        verdict = "missed"
    else:
        verdict = "not decided yet" if left else "met"
    spent = sum(trained.values())
    measured = (
        f"Trained: {len(trained)} of {len(cells)} cells; their training loops add up to {spent:.0f} s, about"
        f" {so_far:.1f} min at {AT_ONCE} cells at a time ({so_far / TARGET_MIN:.1f} times the target)."
    )
    if left:
        measured += (
            f" Projected for all {len(cells)}: about {projected:.0f} min, each cell not run yet at its algo's"
            " median ms per learning step above (all trained cells' median where its algo has none)."
        )
    why = (
        f"**Target {verdict}.** A cell's time is its learning steps times the time per step. The presets fix the"
        f" steps (RL Zoo's `n_timesteps`, `train_freq` and `gradient_steps`): {total_steps:,} for these"
        f" {len(cells)} cells, each one update of all {seeds} seeds' {widths} networks on their minibatches. Even"
        f" at the fastest time per step measured here ({min(every) * 1e3:.0f} ms, its env steps and evaluations"
        f" included) they would take about {fastest:.0f} min at {AT_ONCE} cells at a time."
    )
    return [*lines, "", *textwrap.wrap(measured, 110), "", *textwrap.wrap(why, 110), ""]


def curves_figure(res: Results, presets: list[str]) -> Any:
    """IQM of the periodic greedy evaluations against env steps, with its 95% stratified-bootstrap band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dqn_patrol.analysis.curves import CURVE_RESAMPLES, iqm_band

    shown = [p for p in presets if any(c.preset == p for c in res.curves)]
    if not shown:
        return None
    fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.4), squeeze=False)
    for ax, preset in zip(axes[0], shown, strict=True):
        for cell, curves in ((c, v) for c, v in res.curves.items() if c.preset == preset):
            steps, mid, lo, hi = iqm_band(curves, resamples=CURVE_RESAMPLES)
            (line,) = ax.plot(steps, mid, label=cell.algo)
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_title(f"zoo={preset}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("greedy return (IQM)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.classic", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--presets", default=",".join(PRESETS), help=f"comma-separated, of {', '.join(PRESETS)}")
    parser.add_argument("--algos", default=",".join(ALGOS), help=f"comma-separated, of {', '.join(ALGOS)}")
    parser.add_argument("--jobs", type=int, default=2, help="cells at a time (default 2: one per CPU)")
    parser.add_argument("--runs", type=Path, default=None, help="where the runs go (default outputs/classic/seeds<S>)")
    parser.add_argument("--out", type=Path, default=None, help="the report's dir (default: see the module doc)")
    parser.add_argument(
        "--report-only", action="store_true", help="write the report from the runs and records there are"
    )
    args = parser.parse_args(argv)
    presets, algos = args.presets.split(","), args.algos.split(",")
    bad = [p for p in presets if p not in PRESETS] + [a for a in algos if a not in ALGOS]
    if bad or args.seeds < 1 or args.jobs < 1:
        what = f"unknown {', '.join(bad)}" if bad else "--seeds and --jobs must be >= 1"
        raise SystemExit(f"error: {what} (presets: {', '.join(PRESETS)}; algos: {', '.join(ALGOS)})")
    cells = [Cell(p, a) for p in presets for a in algos]
    every = [Cell(p, a) for p in PRESETS for a in ALGOS]  # the report shows every cell of the runs dir
    runs = args.runs or RUNS / f"seeds{args.seeds}"
    out = args.out or (OUT if args.seeds == SEEDS else runs / "report")
    if args.report_only:
        timing_path = runs / "timing.json"
        timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    else:
        records = Records.read(out)  # a bad record is refused before hours of training, not after
        for cell in every:
            records.of(cell, args.seeds)
        timing = run_cells(cells, args.seeds, runs, args.jobs)
    report(every, args.seeds, runs, out, timing)
    print(f"report: {out / 'classic.md'}")


if __name__ == "__main__":
    main()
