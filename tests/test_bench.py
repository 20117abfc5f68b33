"""Issue 5: ``make bench`` (experiments/bench/run.py) in its quick smoke mode writes every section."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.conftest import PYTHON, ROOT


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict]:
    out = tmp_path_factory.mktemp("bench") / "results.md"
    cmd = [PYTHON, "-m", "experiments.bench.run", "--quick", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = out.read_text()
    assert proc.stdout.strip() == text.strip()  # printed and written
    return text, json.loads(out.with_suffix(".json").read_text())


@pytest.mark.slow
def test_quick_bench_writes_every_section(quick_report: tuple[str, dict]) -> None:
    from experiments.bench.run import SECTIONS

    text, raw = quick_report
    for title in SECTIONS:
        assert title in text, title
    assert "Quick smoke mode" in text
    assert "CPU:" in text and "torch " in text
    assert "steps/s" in text
    assert "Overhead of TensorBoard logging" in text
    assert len(raw["log_ab"]["diffs_pct"]) == len(raw["log_ab"]["on_s"]) == 2  # in-process pairs (quick)
    assert "644 bytes" in text  # 4 * (2 * 79 + 3) for the default ptz observation
    batched = raw["throughput"]["runs"]["batched"]
    assert len(batched) == 1 and batched[0]["agent_steps"] == 4 * 300  # K = 4 agents x 300 steps (quick)
    assert raw["profile"]["parts"]["learning step"] > 0
    from experiments.bench.run import GRADIENT, LEARN_PARTS, OPT_STEP, TARGET_FORWARD

    parts = raw["profile"]["learn_parts"]
    assert set(parts) == set(LEARN_PARTS) and min(parts[k] for k in (GRADIENT, OPT_STEP, TARGET_FORWARD)) > 0
    assert abs(sum(parts.values()) - raw["profile"]["learn_s"]) < 1e-6 * raw["profile"]["learn_s"] + 1e-9
    assert raw["env"]["raw_sps"] > 0
    ceiling = raw["ceiling"]  # the batch's arithmetic alone (its figures are the bench's, not a test's)
    assert "Ceiling of the arithmetic" in text and ceiling["k"] == raw["budget"]["batched_k"]
    assert 0 < ceiling["sps"] < ceiling["learn_only_sps"]  # acting only adds time
    breakdown = raw["batched_breakdown"]  # the batched loop split by component
    assert "Where a batched run's time goes" in text and breakdown["parts"]["learning step"] > 0
    other = breakdown["parts"]["other (loop body, episode bookkeeping, mu schedule)"]
    assert 0 <= other < breakdown["loop_s"]  # no call timed twice (nested wrappers would make it negative)
    runs = raw["throughput"]["runs"]  # the batched bound: the same run with learning moved past the budget
    assert runs["batched"][0]["learn_steps"] == 4 * (300 - 200) // 5  # K = 4, a learning step every 5 after 200
    assert runs["batched_no_learning"][0]["learn_steps"] == 0
    assert runs["batched_no_learning"][0]["agent_steps"] == 4 * 300
    assert "What 50x at K = 4 would take" in text and ceiling["matmul_peak"] > 0


@pytest.mark.slow
def test_quick_bench_compares_with_sb3(quick_report: tuple[str, dict]) -> None:
    pytest.importorskip("stable_baselines3")
    text, raw = quick_report
    assert "Stable-Baselines3 DQN |" in text
    assert "ratio ours / SB3" in text
    sb3 = raw["throughput"]["runs"]["sb3"][0]
    assert sb3["env_steps"] == 600
    assert sb3["n_updates"] == (600 - 200) // 5  # the same learning steps as ours
    assert sb3["optimizer"] == "RMSprop"


def test_sb3_kwargs_match_table1() -> None:
    from experiments.bench.sb3_worker import sb3_kwargs

    kw = sb3_kwargs(0)
    assert kw["target_update_interval"] == 1000  # 200 learning steps x 5 env steps
    assert kw["exploration_initial_eps"] == kw["exploration_final_eps"] == 0.1
    assert (kw["learning_rate"], kw["gamma"], kw["batch_size"], kw["buffer_size"]) == (0.01, 0.9, 32, 20000)
    assert Path(ROOT / "experiments" / "bench" / "run.py").exists()


def test_learning_step_flops_counts_the_products_by_hand() -> None:
    from experiments.bench.run import learning_step_flops

    # Widths 3 -> 2 -> 1, one transition: each forward pass is 3*2 + 2*1 = 8 multiply-adds (Target_net on s',
    # Eval_net on s), dL/dW another 8, dL/dh of the hidden layer 2 (none for the input): 26, or 52 FLOP.
    assert learning_step_flops((3, 2, 1), 1) == 52
    assert learning_step_flops((3, 2, 1), 4) == 4 * 52  # every product is linear in the minibatch
    # The default net on ring30's observation, 79 -> 64 -> 64 -> 4, minibatch 32: a forward pass is
    # 5,056 + 4,096 + 256 = 9,408 multiply-adds a transition (x 3 products, x 32), dL/dh 4,096 + 256 (x 32).
    assert learning_step_flops((79, 64, 64, 4), 32) == 2_084_864


def test_goal_budget_splits_a_lockstep() -> None:
    from experiments.bench.run import goal_budget

    g = goal_budget(k=32, goal_sps=320_000, rest_sps=640_000, greedy_s=10e-6, learn_every=5, learn_s=1e-3)
    assert g["lockstep_s"] == pytest.approx(100e-6)  # 32 agent steps at 320k/s
    assert g["rest_s"] == pytest.approx(50e-6)
    assert g["left_s"] == pytest.approx(40e-6)  # 100 - 50 - 10
    assert g["learn_allowed_s"] == pytest.approx(200e-6)  # one learning step per 5 locksteps
    assert g["speedup_needed"] == pytest.approx(5.0)
    tight = goal_budget(k=32, goal_sps=320_000, rest_sps=320_000, greedy_s=0, learn_every=5, learn_s=1)
    assert tight["learn_allowed_s"] == pytest.approx(0) and tight["speedup_needed"] == float("inf")
