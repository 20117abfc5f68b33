"""``python -m dqn_patrol.compare``: grouping by overrides, each measure's statistics against a direct computation,
a real multirun with periodic evaluation end to end, and one-line refusals that write nothing."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import yaml

from dqn_patrol.analysis.censored import censored_iqm
from dqn_patrol.analysis.compare import curve_tags, group_of, load, report
from dqn_patrol.analysis.stats import clopper_pearson, iqm, stratified_bootstrap_ci
from tests.conftest import PYTHON, ROOT

RESAMPLES = 500


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_a_group_is_the_overrides_that_change_what_is_trained():
    overrides = ["seed=3", "algo=double", "hydra.launcher.n_jobs=2", "train.num_seeds=4", "agent.lr=0.001"]
    assert group_of([*overrides, "train.progress=false", "device=cpu"]) == "agent.lr=0.001 algo=double"
    assert group_of(["train.max_env_steps=9000"]) == "train.max_env_steps=9000"  # a budget is a group
    assert group_of(["seed=1"]) == "defaults"
    # as typed for a single run, and as Hydra records a sweep's job: one group
    typed, recorded = ["train.stop_on_loop=false", "agent.lr=1e-3"], ["train.stop_on_loop=False", "agent.lr=0.001"]
    assert group_of(typed) == group_of(recorded) == "agent.lr=0.001 train.stop_on_loop=False"


def test_censored_pairs_are_decided_only_where_the_earlier_time_is_an_event():
    """Gehan's scoring: a run without a loop that ended early (a smaller budget) is not faster than a run that
    completed one later; its pair is undecided (half). With one budget it is the plain probability of improvement."""
    from dqn_patrol.analysis.censored import censored_improvement, probability_of_improvement

    short_budget, late_loop = np.array([[100.0, 0.0]]), np.array([[500.0, 1.0]])
    assert censored_improvement(short_budget, late_loop) == 0.5  # counting 100 < 500 would give 1.0
    assert censored_improvement(np.array([[300.0, 1.0]]), np.array([[1000.0, 0.0]])) == 1.0
    assert censored_improvement(np.array([[1000.0, 0.0]]), np.array([[300.0, 1.0]])) == 0.0
    a = np.array([[200.0, 1], [400, 1], [1000, 0], [700, 1]])
    b = np.array([[300.0, 1], [1000, 0], [1000, 0], [400, 1], [900, 1]])
    assert censored_improvement(a, b) == probability_of_improvement(a[:, 0], b[:, 0])


def test_the_share_of_runs_with_a_loop_is_drawn_as_far_as_every_run_is_known():
    from dqn_patrol.analysis.compare import share_horizon

    assert share_horizon(np.array([[300.0, 1], [1000, 0], [800, 0]])) == 800  # the first end of a run without one
    assert share_horizon(np.array([[300.0, 1], [500, 1]])) == 500  # all done: to the last loop


def test_with_nothing_to_draw_no_figure_is_linked_and_an_old_one_goes(tmp_path: Path, capsys):
    from dqn_patrol.compare import main

    for seed in range(2):  # Gymnasium-like runs without event files: no curve to draw
        write_run(tmp_path / "s", f"seed{seed}", ["env.id=CartPole-v1"], seed, final_score=100.0 + seed)
    out = tmp_path / "out"
    out.mkdir()
    (out / "curves.png").write_bytes(b"an older comparison's figure")
    assert main([str(tmp_path / "s"), "--out", str(out), "--resamples", "100"]) == 0
    assert not (out / "curves.png").exists() and "![curves]" not in (out / "compare.md").read_text()
    assert "| final weights' greedy score | 100.5 [100, 101] |" in (out / "compare.md").read_text()


def write_run(root: Path, rel: str, overrides: list[str], seed: int, **metrics: object) -> None:
    job = root / rel
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([*overrides, f"seed={seed}"]))
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"seed": seed, "train": {"num_seeds": 1}}))
    (job / "metrics.json").write_text(json.dumps({"seed": seed, "env_steps": 1000, **metrics}))


# (segments reached, first greedy loop's env step or None) per seed; the dqn group is split over two sweep dirs
DQN = [(16, 400), (16, 700), (9, None), (16, 550), (3, None), (16, 900)]
DOUBLE = [(16, 300), (16, 450), (16, 350), (12, None), (16, 600)]


def fake_sweeps(tmp_path: Path) -> list[Path]:
    a, b = tmp_path / "a", tmp_path / "b"
    for seed, (segments, loop) in enumerate(DQN):
        root = a if seed < 3 else b
        write_run(
            root,
            f"dqn/seed{seed}",
            ["algo=dqn", "train.progress=false"],
            seed,
            greedy_segments_reached=segments,
            greedy_loop_completed=segments == 16,
            first_greedy_loop_env_step=loop,
        )
    for seed, (segments, loop) in enumerate(DOUBLE):
        write_run(
            b,
            f"double/seed{seed}",
            ["algo=double"],
            seed,
            greedy_segments_reached=segments,
            greedy_loop_completed=segments == 16,
            first_greedy_loop_env_step=loop,
        )
    (b / "double" / "seed9" / ".hydra").mkdir(parents=True)  # a job that failed: no metrics.json
    (b / "double" / "seed9" / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["algo=double", "seed=9"]))
    return [a, b]


def poi(a: list[float], b: list[float]) -> float:
    """P(A > B) + P(A = B) / 2 by counting every pair."""
    return float(np.mean([(x > y) + 0.5 * (x == y) for x in a for y in b]))


def test_each_measure_equals_its_direct_computation(tmp_path: Path):
    sweeps = fake_sweeps(tmp_path)
    jobs = load(sweeps)
    md = report(jobs, sweeps, resamples=RESAMPLES)
    assert "| algo=dqn | 6 | 0 |" in md and "| algo=double | 5 | 1 |" in md  # pooled over both dirs; one failed
    seg = {g: [float(s) for s, _ in runs] for g, runs in (("dqn", DQN), ("double", DOUBLE))}
    for g in ("dqn", "double"):
        value, ci = stratified_bootstrap_ci([np.array(seg[g])], iqm, resamples=RESAMPLES)
        assert ci is not None
        assert f"{value:.4g} [{ci[0]:.4g}, {ci[1]:.4g}]" in md
    k, n = sum(s == 16 for s, _ in DQN), len(DQN)
    lo, hi = clopper_pearson(k, n)
    assert f"{k}/{n} [{lo:.0%}, {hi:.0%}]" in md
    # env steps to the first loop: a run without one counts at its env_steps (1000), censored
    times = np.array([t if t is not None else 1000 for _, t in DOUBLE], dtype=float)
    observed = np.array([t is not None for _, t in DOUBLE])
    assert f"{censored_iqm(times, observed).value:.0f} [" in md
    assert "KM median 450" in md  # double: 300 350 450 | 600, censored 1000: half done by 450
    row = next(line for line in md.splitlines() if line.startswith("| algo=dqn | algo=double |"))
    cells = [c.strip() for c in row.strip("|").split("|")][2:]
    assert cells[0].startswith(f"{poi(seg['dqn'], seg['double']):.2f} [")  # segments: higher is better
    dqn_t = [t if t is not None else 1000 for _, t in DQN]
    assert cells[1].startswith(f"{poi([-t for t in dqn_t], [-t for t in times]):.2f} [")  # fewer steps is better
    assert "Too few seeds" not in md  # 5 runs a group is enough (claims.MIN_SEEDS)
    assert "no metrics.json" in md  # the failed job is listed


def test_a_real_multirun_compared_end_to_end(tmp_path: Path):
    sweep, out = tmp_path / "sweep", tmp_path / "out"
    proc = cli(
        "dqn_patrol.train",
        "-m",
        "algo=dqn,double",
        "train.num_seeds=2",
        "train.max_env_steps=600",
        "train.eval_period=200",
        "train.stop_on_loop=false",
        "train.progress=false",
        f"hydra.sweep.dir={sweep}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = load([sweep])
    assert sorted({j.group for j in jobs}) == ["algo=double", "algo=dqn"] and all(j.finished for j in jobs)
    tags = curve_tags(jobs)
    assert {"eval/segments_reached", "eval/completed"} <= set(tags)
    assert all(sorted(curve) == [200, 400, 600] for curve in tags["eval/segments_reached"].values())
    proc = cli("dqn_patrol.compare", str(sweep), "--out", str(out), "--resamples", "200")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"4 runs in 2 groups (0 failed); wrote {out / 'compare.md'}"
    md = (out / "compare.md").read_text()
    assert "| measure | algo=double | algo=dqn |" in md and "segments reached by the final greedy patrol" in md
    assert "Too few seeds for a verdict in algo=double, algo=dqn (fewer than 5 runs)" in md
    assert "Every run has: `train.eval_period=200` `train.max_env_steps=600` `train.stop_on_loop=False`." in md
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert sorted((r["group"], r["seed"]) for r in rows) == [
        ("algo=double", "0"),
        ("algo=double", "1"),
        ("algo=dqn", "0"),
        ("algo=dqn", "1"),
    ]
    assert (out / "curves.png").stat().st_size > 5000
    assert sorted(p.name for p in out.iterdir()) == ["compare.md", "curves.png", "runs.csv"]  # no temp file left


def test_refusals_are_one_line_exit_2_and_write_nothing(tmp_path: Path, capsys):
    from dqn_patrol.compare import main

    empty = tmp_path / "empty"
    empty.mkdir()
    for args, says in (
        ([str(tmp_path / "missing")], "is not a directory"),
        ([str(empty)], "no finished run under"),
        ([str(empty), "--resamples", "0"], "--resamples 0"),
    ):
        assert main(args) == 2  # python -m dqn_patrol.compare exits with it
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and says in err
    assert list(empty.iterdir()) == []
