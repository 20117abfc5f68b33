"""make classic's report: per cell the IQM with its interval, the solved share and the goal, from the runs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dqn_patrol.analysis.stats import iqm, stratified_bootstrap_ci
from experiments.classic import Cell, learning_steps, main, read_peers, report

BEST = [500.0, 480.0, 320.0, 500.0]
FINAL = [200.0, 480.0, 100.0, 500.0]


def fake_runs(root, cell: Cell, env_id: str = "CartPole-v1", charge: float = 30.0, bests=BEST) -> None:
    from torch.utils.tensorboard import SummaryWriter

    for s, (best, final) in enumerate(zip(bests, FINAL, strict=True)):
        d = cell.run_dir(root) / f"seed{s}"
        d.mkdir(parents=True)
        m = {"env_id": env_id, "seed": s, "best_score": best, "final_score": final, "env_steps": 50000}
        m["operation_time_s"] = charge + s  # at the default, the seeds' charges sum to 126 s
        m["best_eval_score"], m["best_eval_env_step"] = 500.0, 2500 * (s + 1)
        (d / "metrics.json").write_text(json.dumps(m))
        w = SummaryWriter(str(d))
        for x, v in ((2500, 20.0 + s), (5000, best)):
            w.add_scalar("eval/return", v, x)
        w.close()


def test_the_report_computes_each_cell_from_its_runs(tmp_path):
    cell = Cell("cartpole", "dqn")
    fake_runs(tmp_path / "runs", cell)
    text = report([cell, Cell("acrobot", "dqn")], 4, tmp_path / "runs", tmp_path / "out", {"cartpole/dqn": 12.0})
    point, ci = stratified_bootstrap_ci([np.array(BEST)], iqm)
    assert ci is not None and f"| dqn | 4 | {point:.1f} [{ci[0]:.1f}, {ci[1]:.1f}] |" in text
    assert "| 3/4 |" in text  # best scores >= CartPole's reward_threshold 475
    assert "| 2/4 |" in text  # final ones
    zoo = float(read_peers()["CartPole-v1"]["rl_zoo"])
    assert f"against RL Zoo's {zoo:g}: {'met' if ci[1] >= zoo else 'missed'}" in text
    assert "Not run yet: acrobot/dqn." in text
    with (tmp_path / "out" / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["best_score"]) for r in rows] == BEST
    assert (tmp_path / "out" / "curves.png").stat().st_size > 0


def test_a_missed_goal_says_by_how_much_and_what_is_known_of_why(tmp_path):
    cell = Cell("cartpole", "rainbow_lite")
    fake_runs(tmp_path / "runs", cell, bests=[400.0, 410.0, 420.0, 430.0])
    text = report([cell], 4, tmp_path / "runs", tmp_path / "out", {})
    _, ci = stratified_bootstrap_ci([np.array([400.0, 410.0, 420.0, 430.0])], iqm)
    assert ci is not None
    assert f"missed, short by {500.0 - ci[1]:.1f} (RL Zoo tuned these settings for DQN; rainbow_lite adds" in text
    assert "Double DQN, dueling heads, 3-step returns, prioritized replay on them untuned" in " ".join(text.split())


def test_a_miss_the_final_weights_reach_names_the_first_top_evaluation_kept(tmp_path):
    cell = Cell("cartpole", "rainbow")
    fake_runs(tmp_path / "runs", cell, bests=[400.0, 410.0, 420.0, 430.0])
    for s in range(4):  # the final weights at the cap
        path = cell.run_dir(tmp_path / "runs") / f"seed{s}" / "metrics.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "final_score": 500.0}))
    text = " ".join(report([cell], 4, tmp_path / "runs", tmp_path / "out", {}).split())
    assert "the final weights' interval [500.0, 500.0] does reach it" in text
    assert "the first evaluation at the top score 500 in 4/4 seeds (env steps 2,500 to 10,000;" in text


def test_an_env_without_a_cleanrl_figure_says_so(tmp_path):
    cell = Cell("lunarlander", "dqn")
    fake_runs(tmp_path / "runs", cell, "LunarLander-v3")
    text = report([cell], 4, tmp_path / "runs", tmp_path / "out", {})
    assert "CleanRL dqn.py: no published figure." in text
    assert f"RL Zoo (on LunarLander-v2): {read_peers()['LunarLander-v3']['rl_zoo']} at" in text  # Gymnasium 1.x: v3


def test_the_time_section_sums_the_charges_and_projects_the_rest(tmp_path):
    cell = Cell("cartpole", "dqn")
    fake_runs(tmp_path / "runs", cell)
    steps = learning_steps("cartpole")
    text = " ".join(
        report([cell, Cell("acrobot", "dqn")], 4, tmp_path / "runs", tmp_path / "out", {"cartpole/dqn": 140.0}).split()
    )
    assert f"| cartpole/dqn | {steps:,} | 126 | {126 / steps * 1e3:.0f} | 140 |" in text
    assert "Trained: 1 of 2 cells; their training loops add up to 126 s, about 1.1 min at 2 cells at a time" in text
    projected = (126 + learning_steps("acrobot") * 126 / steps) / 2 / 60  # acrobot at the one rate measured
    assert f"Projected for all 2: about {projected:.0f} min" in text
    assert "**Target not decided here" in text  # 4 seeds and 2 cells are not the whole of make classic
    (cell.run_dir(tmp_path / "runs") / "train.log").write_text("[t] resuming /x at env step 31100\n")
    text = report([cell], 4, tmp_path / "runs", tmp_path / "out", {"cartpole/dqn": 140.0})
    assert "| 126 | " in text and "| n/a (resumed) |" in text  # the runner's wall misses the earlier session
    text = report([Cell("cartpole", "rainbow")], 4, tmp_path / "runs", tmp_path / "out", {})
    assert "No cell trained yet." in text
    # a cell not run yet goes at its algo's rate, not its preset's: acrobot/rainbow at cartpole/rainbow's
    fake_runs(tmp_path / "runs", Cell("cartpole", "rainbow"), charge=93.0)  # its seeds' charges: 378 s
    cells = [cell, Cell("cartpole", "rainbow"), Cell("acrobot", "rainbow")]
    text = " ".join(report(cells, 4, tmp_path / "runs", tmp_path / "out", {}).split())
    projected = (126 + 378 + learning_steps("acrobot") * 378 / steps) / 2 / 60
    assert f"Projected for all 3: about {projected:.0f} min, each cell not run yet at its algo's" in text


@pytest.mark.parametrize(("charge", "verdict"), [(30.0, "met"), (700.0, "missed")])
def test_the_verdict_is_for_the_whole_grid_at_its_seeds(tmp_path, monkeypatch, charge, verdict):
    import experiments.classic as classic

    monkeypatch.setattr(classic, "SEEDS", 4)
    monkeypatch.setattr(classic, "PRESETS", ("cartpole",))
    monkeypatch.setattr(classic, "ALGOS", ("dqn",))
    cell = Cell("cartpole", "dqn")
    fake_runs(tmp_path / "runs", cell, charge=charge)  # 126 s: 1.1 min; 2806 s: 23.4 min at 2 cells at a time
    text = report([cell], 4, tmp_path / "runs", tmp_path / "out", {})
    assert f"**Target {verdict}.**" in text
    assert "| n/a |" in text  # not resumed, no wall on record


def test_a_cells_learning_steps_follow_from_its_preset():
    """The loop's count of learning steps, read off each preset, is what the committed runs took."""
    from tests.conftest import ROOT

    with (ROOT / "experiments/classic/runs.csv").open() as f:
        taken = {r["preset"]: int(r["total_training_steps"]) for r in csv.DictReader(f)}
    assert taken
    for preset, steps in taken.items():
        assert learning_steps(preset) == steps, preset


def test_bad_arguments_are_one_line(capsys):
    with pytest.raises(SystemExit, match="unknown pong"):
        main(["--presets", "pong", "--report-only"])


def test_the_readmes_figures_against_others_are_the_reports():
    """Every number of the README's "Against others' results" bullets is in the report it names."""
    import re

    from tests.conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    section = readme.split("Against others' results:", 1)[1].split("How fast:", 1)[0]
    bullets = [b for b in section.split("\n- ") if b.strip()]
    assert len(bullets) == 2
    for bullet in bullets:
        report = re.search(r"`(experiments/\S+\.md)`", bullet)
        assert report, bullet
        text = (ROOT / report.group(1)).read_text() + (ROOT / "experiments/classic/peers.csv").read_text()
        design = ROOT / "experiments/peer/design.md"
        text += design.read_text() if design.is_file() else ""
        for number in re.findall(r"(?<![\w.])[-+]?\d[\d,]*(?:\.\d+)?", bullet.replace("`", " ")):
            if number in ("2", "0"):  # "2x", "mu = 0": words, not figures
                continue
            assert number in text, f"{number} of the README is not in {report.group(1)}"


def test_the_readmes_classic_table_is_the_reports():
    """Each row of the README's classic table is its cell's row of classic.md (best and final IQM with their
    solved seeds) with the env's peers.csv figures, and every cell of the report has its row."""
    from tests.conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    bullet = readme.split("- **Classic control, beside RL Zoo and CleanRL**", 1)[1].split("\n- ", 1)[0]
    table = [line.strip() for line in bullet.splitlines() if line.strip().startswith("|")][2:]
    report = (ROOT / "experiments/classic/classic.md").read_text()
    peers = read_peers()
    shown = set()
    for line in table:
        env, algo, best, best_solved, final, final_solved, zoo, cleanrl = (
            c.strip() for c in line.strip("|").split("|")
        )
        section = report.split(f"## {env} (", 1)[1].split("\n## ", 1)[0]
        row = next(r for r in section.splitlines() if r.startswith(f"| {algo} | "))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert (best, best_solved, final, final_solved) == (cells[2], cells[4], cells[5], cells[7]), line
        assert (zoo, cleanrl) == (peers[env]["rl_zoo"], peers[env]["cleanrl"] or "none"), line
        shown.add((env, algo))
    with (ROOT / "experiments/classic/runs.csv").open() as f:
        reported = {(r["env_id"], r["algo"]) for r in csv.DictReader(f)}
    assert shown == reported


def test_a_cell_whose_runs_are_gone_is_reported_from_its_records(tmp_path):
    """outputs/ is not committed: the records the report writes beside it stand in for the runs, curves too."""
    import shutil

    cell, other = Cell("cartpole", "dqn"), Cell("cartpole", "rainbow")
    fake_runs(tmp_path / "runs", cell)
    fake_runs(tmp_path / "runs", other, bests=[400.0, 410.0, 420.0, 430.0])
    (cell.run_dir(tmp_path / "runs") / "train.log").write_text("[t] resuming /x at env step 31100\n")
    out = tmp_path / "out"
    first = report([cell, other], 4, tmp_path / "runs", out, {"cartpole/rainbow": 140.0})
    records = {name: (out / name).read_text() for name in ("runs.csv", "curves.csv", "cells.csv")}
    assert "| n/a (resumed) |" in first and "| 140 |" in first and "not drawn" not in first
    shutil.rmtree(tmp_path / "runs")
    (out / "curves.png").unlink()
    assert report([cell, other], 4, tmp_path / "runs", out, {}) == first
    assert {name: (out / name).read_text() for name in records} == records
    assert (out / "curves.png").stat().st_size > 0
    # training one cell again replaces its records alone
    fake_runs(tmp_path / "runs", other, bests=[500.0, 500.0, 500.0, 500.0])
    again = report([cell, other], 4, tmp_path / "runs", out, {})
    with (out / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["best_score"]) for r in rows] == [*BEST, 500.0, 500.0, 500.0, 500.0]
    assert again.split("| rainbow |", 1)[0] == first.split("| rainbow |", 1)[0]  # cartpole/dqn's row as it was
    assert "| n/a (resumed) |" in again  # and its time, from the record


def test_a_record_without_curves_is_named_and_no_figure_is_left_of_other_runs(tmp_path):
    cell = Cell("cartpole", "dqn")
    fake_runs(tmp_path / "runs", cell)
    out = tmp_path / "out"
    report([cell], 4, tmp_path / "runs", out, {})
    (out / "curves.csv").write_text("preset,algo,seed,env_step,eval_return\n")
    text = " ".join(report([cell], 4, tmp_path / "nothing", out, {}).split())
    assert "Learning curves not drawn: cartpole/dqn: not every seed has periodic evaluations" in text
    assert "curves.png" not in text.replace("`curves.csv`", "") and not (out / "curves.png").exists()
    assert "| dqn | 4 | " in text  # the scores still come from runs.csv


@pytest.mark.parametrize(
    ("name", "content", "says"),
    [
        ("runs.csv", "preset,algo\ncartpole,dqn\n", "its header must be preset,algo,env_id"),
        ("cells.csv", "preset,algo,wall_s,resumed,machine\ncartpole,dqn,12,maybe,x\n", "line 2: resumed must be True"),
        ("cells.csv", "preset,algo,wall_s,resumed,machine\ncartpole,dqn,12\n", "line 2: 5 fields expected"),
        ("curves.csv", "preset,algo,seed,env_step,eval_return\ncartpole,dqn,0,ten,1.0\n", "env_step must be an int"),
    ],
)
def test_a_bad_record_is_one_line_naming_its_file(tmp_path, name, content, says):
    out = tmp_path / "out"
    out.mkdir()
    (out / name).write_text(content)
    with pytest.raises(SystemExit) as err:
        report([Cell("cartpole", "dqn")], 4, tmp_path / "runs", out, {})
    message = str(err.value)
    assert message.startswith(f"error: {out / name}: ") and says in message and "\n" not in message


def test_complete_records_beat_a_cell_part_way_and_bad_seeds_are_refused(tmp_path):
    import shutil

    cell = Cell("cartpole", "dqn")
    fake_runs(tmp_path / "runs", cell)
    out = tmp_path / "out"
    first = report([cell], 4, tmp_path / "runs", out, {})
    shutil.rmtree(cell.run_dir(tmp_path / "runs") / "seed3")  # training it again, part-way
    assert report([cell], 4, tmp_path / "runs", out, {}) == first
    rows = (out / "runs.csv").read_text().splitlines()
    (out / "runs.csv").write_text("\n".join([*rows, rows[1]]) + "\n")  # seed 0 twice
    with pytest.raises(SystemExit, match=r"runs.csv: cartpole/dqn has seeds \[0, 0, 1, 2, 3\], not seeds of 0..3"):
        main(
            [
                "--seeds",
                "4",
                "--presets",
                "cartpole",
                "--algos",
                "dqn",
                "--runs",
                str(tmp_path / "runs"),
                "--out",
                str(out),
            ]
        )
    assert (cell.run_dir(tmp_path / "runs") / "seed3").exists() is False  # refused before training anything


def test_the_committed_report_is_what_its_records_give(tmp_path):
    """experiments/classic/ is generated, never edited: its records alone rewrite classic.md as committed."""
    import shutil

    import experiments.classic as classic
    from tests.conftest import ROOT

    for name in ("runs.csv", "curves.csv", "cells.csv"):
        shutil.copy(ROOT / "experiments/classic" / name, (tmp_path / name))
    cells = [Cell(p, a) for p in classic.PRESETS for a in classic.ALGOS]
    text = report(cells, classic.SEEDS, tmp_path / "no-runs", tmp_path, {})
    assert text == (ROOT / "experiments/classic/classic.md").read_text()
    drawn = "![learning curves](curves.png)" in text
    assert drawn == (ROOT / "experiments/classic/curves.png").is_file() == (tmp_path / "curves.png").is_file()
    for name in ("runs.csv", "curves.csv", "cells.csv"):  # and writes them back as they were
        assert (tmp_path / name).read_text() == (ROOT / "experiments/classic" / name).read_text(), name
