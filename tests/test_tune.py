"""The tuning objective (what ``python -m dqn_patrol.train`` returns) and a real Optuna sweep (marker ``tune``)."""

from __future__ import annotations

import csv
import subprocess

import pytest
import yaml
from conftest import PYTHON, ROOT

from dqn_patrol.analysis.objective import objective, steps_to_first_loop


def _m(first: int | None, total: int) -> dict[str, int | None]:
    return {"first_greedy_loop_learn_step": first, "total_training_steps": total}


def test_a_censored_seed_counts_at_the_learning_steps_it_trained():
    assert steps_to_first_loop(_m(120, 900)) == (120, True)
    assert steps_to_first_loop(_m(None, 900)) == (900, False)


def test_the_objective_is_the_iqm_with_censored_seeds_at_their_budget():
    # times 50, 100, 300 and a censored 760: int(4 / 4) = 1 value cut from each end leaves 100 and 300.
    runs = [_m(100, 760), _m(None, 760), _m(300, 760), _m(50, 760)]
    assert objective(runs) == 200.0
    assert objective([_m(None, 760)]) == 760.0  # a trial that never completes scores its whole budget
    with pytest.raises(ValueError):
        objective([])


def _sweep(out, trials: int) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", "-m", "hydra/sweeper=tune", f"hydra.sweeper.n_trials={trials}",
         "hydra/launcher=joblib", "train.num_seeds=2", "train.max_env_steps=3000", "train.progress=false",
         f"hydra.sweep.dir={out}", "hydra.sweep.subdir=trial${hydra.job.num}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.mark.tune
def test_an_optuna_sweep_minimises_what_train_returns_and_reruns_without_retraining(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="the tune extra is not installed (make tune)")
    sweep = tmp_path / "tune"
    first = _sweep(sweep, trials=4)
    assert first.returncode == 0, first.stderr[-2000:]
    recorded = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    assert set(recorded["best_params"]) == {"mu", "agent.lr", "agent.replace_target_iter"}

    report = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.analysis.tune", str(sweep), "--out", str(tmp_path / "report")],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr
    rows = list(csv.DictReader((tmp_path / "report" / "trials.csv").open()))
    assert [int(r["trial"]) for r in rows] == [0, 1, 2, 3]
    # What each trial returned to Optuna is the objective recomputed from its seeds' metrics.json.
    assert min(float(r["objective"]) for r in rows) == pytest.approx(recorded["best_value"])
    assert "the same as recomputed here" in (tmp_path / "report" / "tune.md").read_text()
    printed = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.analysis.tune", str(sweep), "--best-overrides"],
        cwd=ROOT, capture_output=True, text=True,
    ).stdout.split()  # fmt: skip
    assert dict(o.split("=", 1) for o in printed) == {k: str(v) for k, v in recorded["best_params"].items()}

    # The seeded sampler suggests the same trials again, and finished trials are reported, not retrained.
    again = _sweep(sweep, trials=4)
    assert again.returncode == 0, again.stderr[-2000:]
    assert yaml.safe_load((sweep / "optimization_results.yaml").read_text()) == recorded
    assert again.stderr.count("run already finished") == 8, again.stderr[-2000:]  # 4 trials x 2 seeds
