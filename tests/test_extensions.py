"""The extensions table (dqn_patrol/analysis/extensions.py): exact intervals, censoring, a sweep read back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from dqn_patrol.analysis.extensions import (
    Run,
    censored_quantile,
    clopper_pearson,
    load_runs,
    main,
    median_ratio,
    read_runs,
    summarise,
)


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [(9, 10, 0.5550, 0.9975), (0, 10, 0.0, 0.3085), (10, 10, 0.6915, 1.0), (19, 20, 0.7513, 0.9987)],
)
def test_clopper_pearson_matches_the_exact_binomial_interval(k, n, low, high):
    lo, hi = clopper_pearson(k, n)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)


def run(algo: str, steps: int | None, budget: int = 1000) -> Run:
    return Run(algo, 0, steps is not None, steps, steps if steps is not None else budget, 0.01, 0.001)


def test_censored_runs_count_as_never_not_as_dropped():
    group = [run("a", 100), run("a", 200), run("a", None), run("a", None)]
    assert censored_quantile(group, 0.25) == 100.0
    assert censored_quantile(group, 0.5) == 200.0  # the inverted-CDF median: the 2nd of 4
    assert censored_quantile(group, 0.75) is None  # falls among the censored runs: undefined, not 200
    point, low, high = median_ratio([run("b", 50)] * 4, [run("a", 100)] * 4)
    assert point == low == high == 0.5
    point, _, high = median_ratio([run("b", None)] * 3, [run("a", 100)] * 3)
    assert math.isinf(point) and math.isinf(high)


def test_a_sweep_is_read_back_into_the_table(tmp_path):
    sweep = tmp_path / "sweep"
    for algo, firsts in (("dqn", [300, None]), ("double", [100, 150])):
        job = sweep / algo
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "config.yaml").write_text(
            yaml.safe_dump({"algo": algo, "seed": 0, "train": {"num_seeds": 2}})
        )
        for s, first in enumerate(firsts):
            (job / f"seed{s}").mkdir()
            m = {"seed": s, "first_greedy_loop_learn_step": first, "total_training_steps": first or 500}
            m |= {"final_loss": 0.02, "operation_time_s": 1.0}
            (job / f"seed{s}" / "metrics.json").write_text(json.dumps(m))
    (sweep / "per" / ".hydra").mkdir(parents=True)  # a job that left nothing
    (sweep / "per" / ".hydra" / "config.yaml").write_text(
        yaml.safe_dump({"algo": "per", "seed": 0, "train": {"num_seeds": 1}})
    )
    main([str(sweep), "--out", str(tmp_path / "out")])
    text = (tmp_path / "out" / "extensions.md").read_text()
    assert "| dqn | 2 | 1/2 (50%) |" in text and "| double | 2 | 2/2 (100%) |" in text
    assert "per: " in text and "no metrics.json" in text  # listed, not dropped
    rows = (tmp_path / "out" / "extensions.csv").read_text().splitlines()
    assert rows[0].startswith("algo,n_seeds") and len(rows) == 3
    assert (tmp_path / "out" / "completion.png").stat().st_size > 1000
    # the per-run file gives back the runs, and so the table
    runs, _ = load_runs(sweep)
    assert read_runs(tmp_path / "out" / "runs.csv") == runs
    assert summarise(read_runs(tmp_path / "out" / "runs.csv")) == summarise(runs)


def test_each_ablation_is_compared_with_rainbow_and_judged_by_its_interval():
    """A part whose removal slows rainbow "matters", one whose removal speeds it "hurts", one within noise
    "no effect detected"; dqn and rainbow rows carry no rainbow ratio."""
    from dqn_patrol.analysis.extensions import ablation_findings, summarise
    from dqn_patrol.analysis.stats import fisher_exact, holm

    runs = [run("dqn", 400 + i) for i in range(8)] + [run("rainbow", 100 + i) for i in range(8)]
    runs += [run("rainbow_no_nstep", 300 + i) for i in range(8)]
    runs += [run("rainbow_no_noisy", 50 + i) for i in range(8)]
    runs += [run("rainbow_no_per", s) for s in (90, 95, 100, 104, 108, 110, 115, 120)]
    runs += [run("rainbow_no_c51", None) for _ in range(8)]  # never completes: the completion test decides
    rows = summarise(runs)
    assert [r["algo"] for r in rows] == [
        "dqn",
        "rainbow",
        "rainbow_no_c51",
        "rainbow_no_noisy",
        "rainbow_no_nstep",
        "rainbow_no_per",
    ]
    assert math.isnan(float(rows[1]["ratio_vs_rainbow"]))  # rainbow itself
    c51, noisy, nstep, per = ablation_findings(rows)
    assert noisy.startswith("- **noisy** hurts here") and nstep.startswith("- **nstep** matters")
    assert per.startswith("- **per** no effect detected") and "Holm-adjusted p = 1)" in per
    p = holm([fisher_exact(0, 8, 8, 8), 1.0, 1.0, 1.0])[0]
    assert (
        c51.startswith("- **c51** matters")
        and f"0/8 completed against rainbow's 8/8 (Fisher, Holm-adjusted p = {p:.3g})" in c51
    )
    assert rows[4]["ratio_vs_rainbow"] == pytest.approx(303 / 103)  # the medians' ratio (inverted CDF)


def test_holm_multiplies_by_the_hypotheses_left_and_stays_monotone():
    from dqn_patrol.analysis.stats import holm

    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == [1.0, 1.0]


def test_the_committed_table_is_rebuilt_from_the_committed_per_run_file(tmp_path):
    from dqn_patrol.analysis.extensions import write_csv

    committed = Path(__file__).resolve().parent.parent / "experiments" / "extensions"
    write_csv(summarise(read_runs(committed / "runs.csv")), tmp_path / "extensions.csv")
    assert (tmp_path / "extensions.csv").read_text() == (committed / "extensions.csv").read_text()
