"""``python -m dqn_patrol.analysis.tune SWEEP_DIR [--held-out DIR] --out DIR``: the report of ``make tune``.

Reads every trial of a ``hydra/sweeper=tune`` (Optuna) sweep, recomputes each trial's objective from its seeds'
``metrics.json`` with the function the trials returned (objective.py), and writes ``tune.md`` (the best
parameters, the best and the defaults on held-out seeds, every trial), ``trials.csv`` (one row per trial: its
parameters, ``n_seeds``, ``completed`` and ``objective``) and ``objective.png`` (objective against trial, with the
best so far). ``--best-overrides`` prints the best trial's parameters as overrides, for a held-out run.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from dqn_patrol.analysis.figures import save_figure
from dqn_patrol.analysis.objective import NAME, objective, steps_to_first_loop
from dqn_patrol.analysis.stats import clopper_pearson, iqm, stratified_bootstrap_ci


@dataclass
class Trial:
    number: int  # Hydra's job number: Optuna's trial number
    params: dict[str, str]  # the overrides the sweeper chose (the swept keys only)
    n_seeds: int
    completed: int  # seeds whose greedy patrol completed the loop
    objective: float


def _swept(trials: list[tuple[int, dict[str, str]]], results: Path) -> list[str]:
    """The keys the sweeper chose: from its record (``optimization_results.yaml``, written when the sweep ends),
    else those whose value differs between trials."""
    if results.is_file():
        return list((yaml.safe_load(results.read_text()) or {}).get("best_params", {}))
    first = trials[0][1] if trials else {}
    return [k for k in first if len({given.get(k) for _, given in trials}) > 1] or list(first)


def _seed_dirs(job: Path) -> list[Path]:
    """The run dirs of a job's seeds (the job itself for one seed), from its recorded config."""
    cfg = yaml.safe_load((job / ".hydra" / "config.yaml").read_text())
    k = int(cfg["train"]["num_seeds"])
    return [job] if k == 1 else [job / f"seed{int(cfg['seed']) + i}" for i in range(k)]


def load_trials(sweep: Path) -> tuple[list[Trial], list[str]]:
    """Every finished trial under ``sweep`` in trial order, and the trial dirs that left no results."""
    found, failed = [], []
    for hydra_file in sweep.glob("*/.hydra/hydra.yaml"):
        job = hydra_file.parent.parent
        number = int(yaml.safe_load(hydra_file.read_text())["hydra"]["job"]["num"])
        overrides = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()) or []
        given = dict(o.split("=", 1) for o in overrides)
        dirs = _seed_dirs(job)
        k = len(dirs)
        if not all((d / "metrics.json").is_file() for d in dirs):
            failed.append(f"trial {number}: {job} (a seed has no metrics.json)")
            continue
        runs = [json.loads((d / "metrics.json").read_text()) for d in dirs]
        done = sum(steps_to_first_loop(m)[1] for m in runs)
        found.append((number, given, k, done, objective(runs)))
    keys = _swept([(f[0], f[1]) for f in found], sweep / "optimization_results.yaml")
    trials = [Trial(n, {key: given[key] for key in keys if key in given}, k, d, v) for n, given, k, d, v in found]
    return sorted(trials, key=lambda t: t.number), sorted(failed)


@dataclass
class HeldOut:
    name: str  # "best" or "default"
    seeds: str
    completed: int
    n_seeds: int
    objective: float
    ci: tuple[float, float] | None  # stratified-bootstrap 95% interval of the IQM
    times: list[float]  # each seed's steps to the first loop (censored at its budget)


def load_held_out(root: Path) -> list[HeldOut]:
    """The held-out runs under ``root`` (``best/`` and ``default/``), those that finished."""
    rows = []
    for name in ("best", "default"):
        job = root / name
        if not (job / ".hydra" / "config.yaml").is_file():
            continue
        dirs = _seed_dirs(job)
        if not all((d / "metrics.json").is_file() for d in dirs):
            continue
        runs = [json.loads((d / "metrics.json").read_text()) for d in dirs]
        times = [float(steps_to_first_loop(m)[0]) for m in runs]
        _, ci = stratified_bootstrap_ci([times], iqm)
        seeds = [int(m["seed"]) for m in runs]
        rows.append(
            HeldOut(
                name, f"{min(seeds)}..{max(seeds)}", sum(steps_to_first_loop(m)[1] for m in runs), len(runs),
                objective(runs), ci, times,
            )
        )  # fmt: skip
    return rows


def best(trials: list[Trial]) -> Trial:
    """The trial with the lowest objective (the first of equals, as Optuna keeps it)."""
    return min(trials, key=lambda t: (t.objective, t.number))


def _best_so_far(trials: list[Trial]) -> list[float]:
    out: list[float] = []
    for t in trials:
        out.append(min(t.objective, out[-1]) if out else t.objective)
    return out


def write_markdown(
    trials: list[Trial], failed: list[str], recorded: dict[str, Any], held_out: list[HeldOut], out: Path
) -> None:
    top = best(trials)
    keys = list(top.params)
    lines = [
        "# Tuning: Optuna (TPE) on the patrol task",
        "",
        "Regenerate with `make tune` (the search space: conf/hydra/sweeper/tune.yaml).",
        "",
        f"Objective, minimised: the {NAME}, over each trial's {top.n_seeds} batched seeds.",
        "",
        f"**Best of {len(trials)} trials: trial {top.number}, objective {top.objective:g}** "
        f"({top.completed}/{top.n_seeds} seeds completed the loop) with "
        + ", ".join(f"`{k}={v}`" for k, v in top.params.items())
        + ".",
        "",
    ]
    if recorded:
        same = abs(float(recorded.get("best_value", "nan")) - top.objective) < 1e-9
        lines += [
            f"The sweeper recorded best value {recorded.get('best_value')} in optimization_results.yaml: "
            + ("the same as recomputed here." if same else "NOT the value recomputed here (a trial is missing?)."),
            "",
        ]
    if held_out:
        lines += [
            "## On held-out seeds",
            "",
            "The tuner chose the best trial on the seeds it trained, so its score there is optimistic; here the best "
            "parameters and the defaults (`variant=dqn`: mu = 0 and the paper's Table 1 agent) train seeds the tuner "
            "never saw, with the same budget.",
            "",
            "| run | seeds | completed [95% CI] | objective (IQM) [95% CI] |",
            "|---|---|---|---|",
        ]
        for h in held_out:
            low, high = clopper_pearson(h.completed, h.n_seeds)
            ci = f"[{h.ci[0]:g}, {h.ci[1]:g}]" if h.ci else "(no interval)"
            lines.append(
                f"| {h.name} | {h.seeds} | {h.completed}/{h.n_seeds} [{low:.0%}, {high:.0%}] | {h.objective:g} {ci} |"
            )
        if [h.name for h in held_out] == ["best", "default"]:
            ratio, rci = stratified_bootstrap_ci([held_out[0].times, held_out[1].times], lambda a, b: iqm(a) / iqm(b))
            if rci is None:
                verdict = "too few seeds for an interval"
            elif rci[1] < 1:
                verdict = "the tuned parameters are faster on seeds they were not chosen on"
            elif rci[0] > 1:
                verdict = "the tuned parameters are slower on seeds they were not chosen on"
            else:
                verdict = "not resolved: the interval holds 1, so these seeds do not tell the two apart"
            where = f" [{rci[0]:.2f}, {rci[1]:.2f}]" if rci else ""
            lines += ["", f"IQM ratio best / default: {ratio:.2f}{where}: {verdict}."]
        lines += [
            "",
            "Completion: exact (Clopper-Pearson) interval. IQM: stratified-bootstrap percentile interval (10,000 "
            "resamples).",
            "",
        ]
    lines += [
        "## Every trial",
        "",
        "A trial's objective is a lower bound when some of its seeds never completed the loop (they count at their "
        "budget); a trial with fewer completions than another is worse than its objective alone says.",
        "",
        "| trial | " + " | ".join(f"`{k}`" for k in keys) + " | completed | objective |",
        "|---|" + "---|" * len(keys) + "---|---|",
    ]
    for t in trials:
        cells = [_short(t.params.get(k, "")) for k in keys]
        lines.append(f"| {t.number} | " + " | ".join(cells) + f" | {t.completed}/{t.n_seeds} | {t.objective:g} |")
    if failed:
        lines += ["", "Trials with no results (rerun `make tune` to finish them):", ""]
        lines += [f"- {f}" for f in failed]
    lines += ["", "![objective against trial](objective.png)", ""]
    out.write_text("\n".join(lines))


def _short(value: str) -> str:
    try:
        return f"{float(value):.4g}"
    except ValueError:
        return value


def write_csv(trials: list[Trial], out: Path) -> None:
    keys = list(dict.fromkeys(k for t in trials for k in t.params))
    with out.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["trial", *keys, "n_seeds", "completed", "objective"])
        for t in trials:
            writer.writerow([t.number, *[t.params.get(k, "") for k in keys], t.n_seeds, t.completed, t.objective])


def plot(trials: list[Trial], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    xs = [t.number for t in trials]
    ax.plot(xs, [t.objective for t in trials], "o", label="trial")
    ax.step(xs, _best_so_far(trials), where="post", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("IQM learning steps to the first greedy loop")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.analysis.tune", description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--out", type=Path, default=Path("experiments/tune"))
    parser.add_argument("--held-out", type=Path, help="a dir holding best/ and default/ runs on held-out seeds")
    parser.add_argument("--best-overrides", action="store_true", help="print the best trial's overrides and stop")
    args = parser.parse_args(argv)
    if not args.sweep.is_dir():
        print(f"error: {args.sweep}: no such sweep directory", file=sys.stderr)
        sys.exit(2)
    try:
        trials, failed = load_trials(args.sweep)
    except (OSError, yaml.YAMLError, KeyError, ValueError, TypeError) as err:
        print(f"error: {args.sweep}: not a readable tuning sweep ({type(err).__name__}: {err})", file=sys.stderr)
        sys.exit(2)
    if not trials:
        print(f"error: {args.sweep}: no finished trials found", file=sys.stderr)
        sys.exit(2)
    if args.best_overrides:
        print(" ".join(f"{k}={v}" for k, v in best(trials).params.items()))
        return
    results = args.sweep / "optimization_results.yaml"
    recorded = yaml.safe_load(results.read_text()) if results.is_file() else {}
    held_out = load_held_out(args.held_out) if args.held_out else []
    args.out.mkdir(parents=True, exist_ok=True)
    write_markdown(trials, failed, recorded or {}, held_out, args.out / "tune.md")
    write_csv(trials, args.out / "trials.csv")
    plot(trials, args.out / "objective.png")
    print(f"wrote {args.out}/tune.md, trials.csv, objective.png ({len(trials)} trials)", file=sys.stderr)


if __name__ == "__main__":
    main()
