"""``make study`` in a smoke run: every part it runs is reported, a rerun trains nothing, seeds are common."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from experiments.study import BUDGET, OUT, SEEDS, cells, render
from tests.conftest import PYTHON, ROOT


def test_every_cell_is_named_by_its_factors_and_the_parts_are_the_study_s():
    grid = cells()
    assert len({c.name for c in grid}) == len(grid) == 72
    counts = {p: sum(c.part == p for c in grid) for p in "ABCDEF"}
    assert counts == {"A": 16, "B": 16, "C": 4, "D": 6, "E": 24, "F": 6}
    a = [c for c in grid if c.part == "A"]
    assert {(c.factors["mu"], c.factors["gamma"]) for c in a} == {
        (mu, g) for mu in (0.0, 0.02, 0.05, 0.08, 0.1, 0.12, 0.2, 0.5) for g in (0.9, 0.95)
    }
    assert all("train.stop_on_loop=false" in c.overrides for c in grid if c.part == "B")  # a fixed horizon


def smoke_study(tmp_path, parts: str) -> tuple[Path, Path, list[str]]:
    """Run a 2-seed, 700-step study of ``parts``; its sweep dir, report dir and command (asserting it succeeded)."""
    sweep, out = tmp_path / "sweep", tmp_path / "report"
    cmd = [PYTHON, "-m", "experiments.study", "--seeds", "2", "--budget", "700", "--parts", parts]
    cmd += ["--sweep", str(sweep), "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return sweep, out, cmd


@pytest.mark.slow
def test_a_smoke_study_reports_its_cells_and_a_rerun_trains_nothing(tmp_path):
    sweep, out, cmd = smoke_study(tmp_path, "ACD")
    rows = list(csv.DictReader((out / "cells.csv").open()))
    assert len(rows) == 16 + 4 + 6 and all(r["n_seeds"] == "2" for r in rows)
    assert {"mu", "gamma", "completion_rate", "completion_low", "iqm_steps_to_first_loop", "shaping"} <= set(rows[0])
    md = (out / "study.md").read_text()
    assert "## A. The loitering boundary" in md and "## C." in md and "A/A control" in md
    assert "With 2 seeds a cell the intervals mean little" in md  # the report says so
    assert (out / "boundary.png").stat().st_size > 1000
    # common seeds: seed s of the A/A pair shares its run up to the switch at learning step 500 (past this budget)
    for s in (0, 1):
        a, b = (
            json.loads((sweep / name / f"seed{s}" / "metrics.json").read_text())
            for name in ("D_variantmu1e6", "D_variantchangeable")
        )
        assert a["final_loss"] == b["final_loss"] and a["total_training_steps"] == b["total_training_steps"] == 100
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0 and again.stderr.count("already finished") == 2 * 26
    assert (out / "study.md").read_text() == md
    assert len(json.loads((out / "wall.json").read_text())) == 1  # the rerun trained nothing: no time added
    # the report from its per-run file alone: one row per run, and the same study.md
    runs = list(csv.DictReader((out / "runs.csv").open()))
    assert len(runs) == 2 * 26 and {"cell", "seed", "first_greedy_loop_learn_step", "loss_auc"} <= set(runs[0])
    assert "## Every test of the study, Holm-adjusted by family" in md and "TOST p = " in md
    alone = tmp_path / "alone"
    alone.mkdir()
    for name in ("runs.csv", "wall.json"):
        shutil.copy(out / name, alone / name)
    render(2, alone, [c for c in cells(700) if c.part in "ACD"], 700)
    assert (alone / "study.md").read_text() == md


@pytest.mark.slow
def test_a_smoke_study_of_parts_b_e_f_writes_their_tables_and_figures(tmp_path):
    _, out, _ = smoke_study(tmp_path, "BEF")
    rows = list(csv.DictReader((out / "cells.csv").open()))
    assert len(rows) == 16 + 24 + 6
    assert {"mask_terminal", "hidden", "init", "rmsprop_init", "map", "map_seed", "segments"} <= set(rows[0])
    md = (out / "study.md").read_text()
    assert "## B. Tutorial fidelity" in md and "## E. Generality" in md and "## F. The refined threshold" in md
    assert "Parts A and F together" in md  # part F's bands (over F alone here)
    for figure in ("fidelity.png", "generality.png"):
        assert (out / figure).stat().st_size > 1000, figure


def test_the_committed_study_is_rebuilt_from_its_committed_per_run_file(tmp_path):
    for name in ("runs.csv", "wall.json"):
        shutil.copy(OUT / name, tmp_path / name)
    render(SEEDS, tmp_path, cells(BUDGET), BUDGET)
    assert (tmp_path / "study.md").read_text() == (OUT / "study.md").read_text()
    assert (tmp_path / "cells.csv").read_text() == (OUT / "cells.csv").read_text()
