"""``python -m dqn_patrol.table2``: aggregation of a hand-built sweep, then real multiruns on both launchers."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from dqn_patrol.analysis.aggregate import aggregate, rebuild
from dqn_patrol.analysis.claims import verdict
from dqn_patrol.analysis.jobs import group_label
from dqn_patrol.analysis.stats import bootstrap_mean, bootstrap_ratio
from dqn_patrol.analysis.sweep import load_sweep
from tests.conftest import PYTHON, ROOT

TINY = ["train.max_env_steps=300", "train.stop_on_loop=false", "train.progress=false"]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def step_curve(drop_at: int, n: int = 1500) -> np.ndarray:
    """Loss 1 before learning step ``drop_at``, 0 from it on: converges at drop_at + 80 (test_convergence)."""
    return np.where(np.arange(1, n + 1) < drop_at, 1.0, 0.0).astype(np.float32)


def write_job(
    root: Path,
    rel: str,
    overrides: list[str],
    metrics: dict | None = None,
    losses: np.ndarray | None = None,
    max_env_steps: int | None = None,
) -> Path:
    job = root / rel
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    variant = next(o.split("=")[1] for o in overrides if o.startswith("variant="))
    seed = int(next(o.split("=")[1] for o in overrides if o.startswith("seed=")))
    config = {"variant": {"name": variant}, "seed": seed, "train": {"max_env_steps": max_env_steps}}
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps({"variant": variant, "seed": seed, **metrics}))
    if losses is not None:
        np.save(job / "losses.npy", losses)
    return job


def run_metrics(time_s: float, steps: int, completed: bool, final_loss: float = 0.01) -> dict:
    return {
        "operation_time_s": time_s,
        "total_training_steps": steps,
        "final_loss": final_loss,
        "greedy_loop_completed": completed,
        "first_greedy_loop_learn_step": steps if completed else None,
        "stop_reason": "greedy_loop_completed" if completed else "max_env_steps",
    }


@pytest.fixture
def fake_sweep(tmp_path: Path) -> Path:
    sweep = tmp_path / "sweep"
    # dqn: three seeds converging at 500 + 80, 700 + 80, 900 + 80; 10, 20, 30 s.
    for seed, (t, drop) in enumerate([(10.0, 500), (20.0, 700), (30.0, 900)]):
        write_job(
            sweep,
            f"variants/dqn/seed{seed}/{seed}",
            ["variant=dqn", f"seed={seed}", "train.max_env_steps=5000"],
            run_metrics(t, 1200, completed=seed != 2, final_loss=0.01),
            step_curve(drop),
            max_env_steps=5000,
        )
    # mu05: two seeds; one has the convergence step in metrics.json already (used as is, not recomputed).
    write_job(
        sweep,
        "variants/mu05/seed0/3",
        ["variant=mu05", "seed=0"],
        run_metrics(40.0, 1200, completed=False, final_loss=0.04),
        step_curve(300),
    )
    write_job(
        sweep,
        "variants/mu05/seed1/4",
        ["variant=mu05", "seed=1"],
        {**run_metrics(50.0, 1200, completed=False, final_loss=0.06), "convergence_step": 400},
        step_curve(300),
    )
    # changeable: one run with a curve too short to converge.
    write_job(
        sweep,
        "variants/changeable/seed0/5",
        ["variant=changeable", "seed=0"],
        run_metrics(5.0, 100, completed=True),
        np.ones(100, dtype=np.float32),
    )
    # a failed job (Hydra wrote .hydra/, the run died before metrics.json) and an ablation run.
    write_job(sweep, "variants/mu1e6/seed0/6", ["variant=mu1e6", "seed=0", "agent.lr=0.5"])
    write_job(
        sweep,
        "segments1/dqn/seed0/0",
        ["variant=dqn", "seed=0", "env.segments=1", "train.max_env_steps=300"],
        run_metrics(1.0, 1200, completed=False),
        step_curve(200),
        max_env_steps=300,
    )
    return sweep


def test_group_labels_split_ablations_but_not_budgets_or_launchers():
    assert group_label("dqn", ["variant=dqn", "seed=3", "train.max_env_steps=9", "hydra/launcher=joblib"]) == "dqn"
    assert group_label("dqn", ["variant=dqn", "env.segments=1", "+agent.lr=0.1"]) == "dqn, agent.lr=0.1, env.segments=1"


def test_bootstrap_intervals_and_verdicts():
    mean, ci = bootstrap_mean([1.0, 2.0, 3.0, 4.0], resamples=2000, seed=0)
    assert mean == 2.5 and ci is not None and 1.0 <= ci[0] < 2.5 < ci[1] <= 4.0
    assert bootstrap_mean([1.0, 2.0], seed=3) == bootstrap_mean([1.0, 2.0], seed=3)  # seeded
    assert bootstrap_mean([7.0]) == (7.0, None)
    r, ci = bootstrap_ratio([1.0, 1.2, 0.8], [2.0, 2.2, 1.8], resamples=2000)
    assert r == pytest.approx(0.5) and ci is not None and ci[0] < 0.5 < ci[1] < 1
    assert verdict((0.4, 0.8), 0.6, "<") == "supported"
    assert verdict((0.8, 1.2), 0.6, "<") == "not supported"
    assert verdict((0.5, 1.2), 0.6, "<") == "inconclusive"
    assert verdict((1.1, 1.5), 0.6, "<") == "not supported (opposite direction)"
    assert verdict((1.1, 1.5), None, ">") == "supported"
    assert verdict(None, 0.6, "<").startswith("inconclusive")


def test_aggregation_of_a_fake_sweep(fake_sweep: Path, tmp_path: Path):
    jobs = load_sweep(fake_sweep)
    by_path = {str(j.path.relative_to(fake_sweep)): j for j in jobs}
    assert len(jobs) == 8 and sum(not j.finished for j in jobs) == 1
    assert by_path["variants/dqn/seed1/1"].value("convergence_step") == 780  # recomputed from losses.npy
    assert by_path["variants/mu05/seed1/4"].value("convergence_step") == 400  # taken from metrics.json
    assert by_path["variants/changeable/seed0/5"].value("convergence_step") is None  # 100 steps: too short
    assert by_path["segments1/dqn/seed0/0"].group == "dqn, env.segments=1"

    out = tmp_path / "out"
    aggregate(fake_sweep, out, resamples=2000)
    for name in ("runs.csv", "table2.md", "loss_curves.png", "metrics.png"):
        assert (out / name).stat().st_size > 500, name
    assert not (out / "route.png").exists()  # no checkpoint in a fake sweep: not drawn, and said so
    assert not list(out.glob(".*tmp*"))

    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == 8
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["overrides"] == "variant=mu1e6 seed=0 agent.lr=0.5"
    assert failed[0]["group"] == "mu1e6, agent.lr=0.5"

    md = (out / "table2.md").read_text()
    assert "7 runs finished, 1 failed" in md
    assert (
        "| `variants/mu1e6/seed0/6` | mu1e6, agent.lr=0.5 | `variant=mu1e6 seed=0 agent.lr=0.5` | no metrics.json |"
        in md
    )
    header = next(line for line in md.splitlines() if line.startswith("| | "))
    assert header == "| | dqn | mu05 | changeable | dqn, env.segments=1 | mu1e6, agent.lr=0.5 |"
    cells = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in md.splitlines() if line.startswith("| ")}
    assert cells["Operation time (s), ours"][0].startswith("20.0 [10.0, ")  # mean of 10, 20, 30; CI from data
    assert cells["Operation time (s), paper"][:3] == ["300", "80", "35"]
    assert cells["Convergence steps, ours"][0].startswith("780 [") and cells["Convergence steps, ours"][0].endswith(
        "(3/3)"
    )
    assert cells["Convergence steps, ours"][2].startswith("— (0/1)")  # the too-short changeable curve
    assert cells["Greedy loop-completion rate, ours"][0].startswith("67% [")
    assert cells["Env-step budget"][0] == "5000" and cells["Env-step budget"][3] == "300"
    # the task's measures: completion with its exact interval (0/2: upper bound 1 - 0.025^(1/2) = 84%)
    completed = next(line for line in md.splitlines() if line.startswith("| Greedy loop completed"))
    assert "| 2/3 [" in completed and "| 0/2 [0%, 84%] |" in completed
    km = next(line for line in md.splitlines() if line.startswith("| Steps to first greedy loop: Kaplan-Meier"))
    assert "not reached" in km  # mu05: no run completed a loop, so no median
    # claim (b), on the task's measure: the geometric-mean ratio of learning steps to the first greedy loop, mu05
    # (both censored at their end, 1200) over dqn (1200, 1200, and one censored at 1200) = 1, censored in both arms
    # (so neither bound); n = 2 / 3, unpaired; too few runs. Power at the claimed 0.69 with no spread: 2 seeds.
    claim_b = next(line for line in md.splitlines() if line.startswith("| (b) "))
    assert "1800 / 2600 = 0.69" in claim_b and "| geometric-mean ratio of " in claim_b
    assert " | 1 (censored runs in both arms: neither bound) | [1, 1] | 2 / 3 | no | unpaired" in claim_b
    assert (
        claim_b.endswith("| too few seeds for a verdict (n = 2 < 5) | 2 |") and "Too few runs for some intervals" in md
    )
    # claim (a) pairs changeable's seeds with mu1e6's: mu1e6 has no finished run, so no pair and no verdict.
    claim_a = next(line for line in md.splitlines() if line.startswith("| (a) "))
    assert " | 0 pairs | " in claim_a and claim_a.endswith("| inconclusive (too few runs) | n/a |")
    # claim (d'): completion 0/2 against 2/3; Fisher's exact test: P(0) + P(2) = 3/10 + 1/10 = 0.4.
    claim_d2 = next(line for line in md.splitlines() if line.startswith("| (d') "))
    assert "0/2" in claim_d2 and "2/3" in claim_d2 and "p = 0.4" in claim_d2
    # claim (d): final loss mu05 / dqn = 0.05 / 0.01 = 5, and every resample agrees: supported.
    claim_d = next(line for line in md.splitlines() if line.startswith("| (d) "))
    # no spread: every resample agrees, but 2 seeds get no verdict
    # no claimed size for (d): no power figure (planning for the measured effect would chase noise)
    assert " | 5 | [4, 6] | " in claim_d and claim_d.endswith("| too few seeds for a verdict (n = 2 < 5) | n/a |")
    # every number of table2.md comes from runs.csv (and report.json's sweep, bootstrap and route): rebuilt equal
    assert rebuild(out) == md
    assert json.loads((out / "report.json").read_text())["resamples"] == 2000


def test_check_rebuilds_a_table_and_refuses_one_its_runs_do_not_give(fake_sweep: Path, tmp_path: Path):
    out = tmp_path / "out"
    aggregate(fake_sweep, out, resamples=200)
    assert cli("dqn_patrol.table2", "--check", str(out)).returncode == 0
    md = (out / "table2.md").read_text()
    (out / "table2.md").write_text(md.replace("| 2/3 [", "| 3/3 [", 1))
    res = cli("dqn_patrol.table2", "--check", str(out))
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "differs" in res.stderr
    res = cli("dqn_patrol.table2")  # neither a sweep nor --check: one line naming both
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--check DIR" in res.stderr


def test_a_bound_keeps_only_the_verdicts_it_allows():
    from dqn_patrol.analysis.claims import LOWER, NEITHER, UPPER

    # a "<" claim (num faster) at claimed 0.5
    assert verdict((0.6, 0.8), 0.5, "<") == "supported"
    assert verdict((0.6, 0.8), 0.5, "<", UPPER) == "supported"  # the truth is lower still
    assert verdict((0.6, 0.8), 0.5, "<", LOWER) == "not supported"  # it may be higher, but not below 0.6
    assert verdict((1.2, 1.5), 0.5, "<", LOWER) == "not supported (opposite direction)"
    assert verdict((1.2, 1.5), 0.5, "<", UPPER).startswith("inconclusive")  # the truth may be below 1
    assert verdict((1.2, 1.5), 0.5, "<", NEITHER).startswith("inconclusive")


def test_gehan_s_permutation_test_finds_the_arm_that_completes_sooner():
    from dqn_patrol.analysis.censored import gehan_test

    fast = np.array([[t, 1.0] for t in (100, 120, 150, 170, 200, 220)])
    slow = np.array([[t, 1.0] for t in (400, 500)] + [[1000, 0.0]] * 4)  # four never completed by the budget
    sooner, later = gehan_test(fast, slow, resamples=2000)
    assert sooner < 0.01 and later > 0.99
    same = gehan_test(fast, fast, resamples=2000)
    assert min(same) > 0.4  # no difference: neither side rejects


def test_cli_exits_1_with_one_line_when_no_job_finished(tmp_path: Path):
    write_job(tmp_path / "s", "dqn/seed0/0", ["variant=dqn", "seed=0"])
    for sweep in (tmp_path / "s", tmp_path / "missing"):
        proc = cli("dqn_patrol.table2", str(sweep), "--out", str(tmp_path / "out"))
        assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: no finished")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # a real multirun on a launcher, then the aggregation (make test-all, and so CI, runs it)
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_multirun_on_a_launcher_then_aggregation(tmp_path: Path, launcher: str):
    sweep, out = tmp_path / "sweep", tmp_path / "out"
    proc = cli(
        "dqn_patrol.train",
        "-m",
        f"hydra/launcher={launcher}",
        "variant=dqn,changeable",
        "seed=0",
        *TINY,
        f"hydra.sweep.dir={sweep}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    # job dirs named by the values: <variant>/<the other overrides>/seed<seed> (train.progress left out)
    for variant in ("dqn", "changeable"):
        rel = f"{variant}/train.max_env_steps=300,train.stop_on_loop=False/seed0"  # as the sweeper writes it
        assert (sweep / rel / "metrics.json").is_file() and (sweep / rel / ".hydra" / "overrides.yaml").is_file()
    if launcher == "joblib":
        proc = cli("dqn_patrol.table2", str(sweep), "--out", str(out), "--resamples", "1000")
        assert proc.returncode == 0, proc.stderr
        assert "2 runs finished, 0 failed" in proc.stdout
    else:
        aggregate(sweep, out, resamples=1000)
    md = (out / "table2.md").read_text()
    assert "| | dqn | changeable |" in md  # train.stop_on_loop and the budget do not split a column
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert [r["status"] for r in rows] == ["finished", "finished"]
    assert {int(r["total_training_steps"]) for r in rows} == {(300 - 200) // 5}
    assert math.isfinite(float(rows[0]["final_loss"]))
    assert (out / "route.png").stat().st_size > 1000  # the changeable run's greedy patrol (Figure 9)


HOW_RUN = ("job", "overrides", "note", "operation_time_s", "first_greedy_loop_time_s")  # differ by design


@pytest.mark.slow
def test_table2_script_batched_and_not_give_the_same_runs(tmp_path):
    """experiments/table2.sh, tiny: BATCHED=1 (the default, ablation beside the variants) and BATCHED=0 train the
    same 10 runs (every metric but the times), and each aggregation lists them all."""
    rows = {}
    committed = {p.name: p.stat().st_mtime_ns for p in (ROOT / "experiments" / "table2").iterdir()}
    for batched in ("1", "0"):
        # Without OUT, a run of fewer seeds than the committed report's writes beside its sweep, never over it
        out = tmp_path / "sweep1" / "report" if batched == "1" else tmp_path / "out0"
        env = {
            "SEEDS": "2",
            "BATCHED": batched,
            "SWEEP": str(tmp_path / f"sweep{batched}"),
            **({} if batched == "1" else {"OUT": str(out)}),
            "MAX_ENV_STEPS": "700",
            "ABLATION_MAX_ENV_STEPS": "500",
            "PYTHON": PYTHON,
            "PATH": "/usr/bin:/bin",
        }
        proc = subprocess.run(
            ["bash", "experiments/table2.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "10 runs finished, 0 failed" in proc.stdout + proc.stderr
        if batched == "1":  # run again: every group is finished, so no job is launched, and the report is the same
            again = subprocess.run(
                ["bash", "experiments/table2.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
            )
            assert again.returncode == 0 and "variants: every group finished, nothing to train" in again.stderr
            assert "ablation: finished, nothing to train" in again.stderr and "Launching" not in again.stderr
        with (out / "runs.csv").open() as fh:
            runs = sorted(csv.DictReader(fh), key=lambda r: (r["group"], r["seed"]))
        rows[batched] = [{k: v for k, v in r.items() if k not in HOW_RUN} for r in runs]
    assert len(rows["1"]) == 10 and {r["group"] for r in rows["1"]} >= {"mu05", "dqn, env.segments=1"}
    assert rows["1"] == rows["0"]
    assert {p.name: p.stat().st_mtime_ns for p in (ROOT / "experiments" / "table2").iterdir()} == committed
    assert (tmp_path / "sweep1" / "variants" / "mu05" / "seed1" / "metrics.json").is_file()  # named by the sweep


def test_every_seed_of_a_batched_job_is_a_run_or_a_listed_failure(tmp_path: Path):
    """A batch of 4 whose seed 2 diverged counts 3 runs and 1 failure; a batch that left nothing counts 4."""
    sweep = tmp_path / "sweep"
    for rel, seeds_done in (("dqn/seed0/0", [0, 1, 3]), ("mu05/seed0/1", [])):
        job = sweep / rel
        variant = rel.split("/")[0]
        (job / ".hydra").mkdir(parents=True)
        overrides = [f"variant={variant}", "seed=0", "train.num_seeds=4"]
        (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        config = {"variant": {"name": variant}, "seed": 0, "train": {"num_seeds": 4, "max_env_steps": 1000}}
        (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
        for s in seeds_done:
            (job / f"seed{s}").mkdir()
            m = {"variant": variant, "seed": s, **run_metrics(1.0, 300, True)}
            (job / f"seed{s}" / "metrics.json").write_text(json.dumps(m))
            np.save(job / f"seed{s}" / "losses.npy", step_curve(200, 300))
    (sweep / "dqn/seed0/0/seed2").mkdir()  # seed 2 diverged: the loop wrote why
    (sweep / "dqn/seed0/0/seed2/failed.json").write_text(json.dumps({"reason": "diverged: loss became nan at 7"}))
    jobs = load_sweep(sweep)
    assert len(jobs) == 8
    failed = sorted((j.variant, j.seed, j.reason) for j in jobs if j.metrics is None)
    assert [(v, s) for v, s, _ in failed] == [("dqn", 2), ("mu05", 0), ("mu05", 1), ("mu05", 2), ("mu05", 3)]
    assert failed[0][2] == "diverged: loss became nan at 7"
    assert all("of a batch of 4 (diverged or killed)" in why for _, _, why in failed[1:])


def test_a_failed_job_of_a_slurm_sweep_is_listed_with_its_slurm_state(fake_sweep: Path, tmp_path: Path):
    # cluster/slurm/sweep_jobs.py leaves each job dir's last Slurm job and its state in the sweep dir.
    (fake_sweep / "slurm_jobs.tsv").write_text(
        "job_dir\tslurm_job\tstate\nvariants/mu1e6/seed0/6\t65_1\tCANCELLED\nvariants/dqn/seed0/0\t65_0\tCOMPLETED\n"
    )
    out = tmp_path / "out"
    aggregate(fake_sweep, out, resamples=200)
    row = next(line for line in (out / "table2.md").read_text().splitlines() if "variants/mu1e6/seed0/6" in line)
    assert row.endswith("; Slurm: CANCELLED (job 65_1) |"), row
    # the Slurm states travel in report.json: the table rebuilds without the sweep dir
    md = (out / "table2.md").read_text()
    shutil.rmtree(fake_sweep)
    assert rebuild(out) == md


def test_the_committed_table2_is_rebuilt_from_its_committed_per_run_file():
    committed = ROOT / "experiments" / "table2"
    assert rebuild(committed) == (committed / "table2.md").read_text()
