"""``make bench`` (experiments/bench/) in its quick smoke mode writes every section."""

from __future__ import annotations

import json
import subprocess
from typing import Any

import numpy as np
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
    positions = [text.index(title) for title in SECTIONS]  # every section, in order
    assert positions == sorted(positions)
    assert "Quick smoke mode" in text
    assert "CPU:" in text and "torch " in text
    assert "steps/s" in text
    assert "Speed goals: one agent at >= 10x" in text and "K = 32 agents at >= 25x" in text
    assert "Ceiling of one agent's arithmetic" in text and raw["ceiling_single"]["k"] == 1
    assert "Overhead of TensorBoard logging" in text
    assert len(raw["log_ab"]["diffs_pct"]) == len(raw["log_ab"]["on_s"]) == 2  # in-process pairs (quick)
    assert "644 bytes" in text  # 4 * (2 * 79 + 3) for the default ptz observation
    replay = raw["replay"]
    assert replay["allocated"] == 644 * 20000 and replay["allocated_k"] == 4 * 644 * 20000  # K = 4 (quick)
    assert replay["allocated_per"] == replay["allocated"] + 8 * 20000  # a float64 priority per transition
    batched = raw["throughput"]["runs"]["batched"]
    assert len(batched) == 1 and batched[0]["agent_steps"] == 4 * 300  # K = 4 agents x 300 steps (quick)
    env = raw["env"]
    assert min(env["raw_sps"], env["rows_1_sps"], env["rows_k_sps"], env["gym_make_sps"]) > 0


@pytest.mark.slow
def test_quick_bench_splits_the_loop_and_the_learning_step(quick_report: tuple[str, dict]) -> None:
    from experiments.bench.breakdown import ACT, ENV, LEARN, OTHER, REPLAY_ADD, REPLAY_SAMPLE
    from experiments.bench.profiling import BACKWARD, EVAL_FORWARD, GLUE, LEARN_PARTS, LOSS, OPT_STEP, TARGET_FORWARD

    text, raw = quick_report
    pr = raw["profile"]
    for parts in (pr["parts"], pr["direct"]["parts"]):  # cProfile and the perf_counter wrappers
        assert min(parts[k] for k in (LEARN, ENV, ACT, REPLAY_ADD, REPLAY_SAMPLE)) > 0
    assert 0 < pr["parts"][OTHER] < pr["loop_s"]  # the rest of the loop: no callee counted twice
    assert pr["direct"]["k"] == 1 and pr["direct"]["steps"] == pr["steps"] == 600
    parts = pr["learn_parts"]  # inside HandLearner.learn
    assert set(parts) == set(LEARN_PARTS)
    assert min(parts[k] for k in (TARGET_FORWARD, EVAL_FORWARD, LOSS, BACKWARD, OPT_STEP)) > 0
    assert 0 < parts[GLUE] < pr["learn_s"]  # learn()'s own lines, the rest of it
    assert pr["explore_s"] is None or 0 < pr["explore_s"] < pr["loop_s"]  # None where comprehensions are inlined
    ceiling = raw["ceiling"]  # the batch's arithmetic alone (its figures are the bench's, not a test's)
    assert "Ceiling of the arithmetic" in text and ceiling["k"] == raw["budget"]["batched_k"]
    assert 0 < ceiling["sps"] < ceiling["learn_only_sps"]  # acting only adds time
    breakdown = raw["batched_breakdown"]  # the batched loop split by component
    assert "Where a batched run's time goes" in text and breakdown["parts"][LEARN] > 0
    assert breakdown["k"] == 4 and breakdown["steps"] == 300
    for bd in (breakdown, pr["direct"]):
        assert 0 <= bd["parts"][OTHER] < bd["loop_s"]  # no call timed twice (nested wrappers would make it negative)
    runs = raw["throughput"]["runs"]  # the batched bound: the same run with learning moved past the budget
    assert runs["batched"][0]["learn_steps"] == 4 * (300 - 200) // 5  # K = 4, a learning step every 5 after 200
    assert runs["batched_no_learning"][0]["learn_steps"] == 0
    assert runs["batched_no_learning"][0]["agent_steps"] == 4 * 300
    assert "What 25x at K = 4 would take" in text and ceiling["matmul_peak"] > 0
    products = raw["products"]["by_k"]  # section 9: the products alone, at K = 1 and the batched K
    assert set(products) == {"1", "4"}
    for p in products.values():
        assert 0 < p["numpy_s"] < p["step_s"] and p["torch_bmm_s"] > 0  # the step makes these products and more
    assert products["4"]["flops"] == 4 * products["1"]["flops"]
    assert "If one agent's step took only its products" in text


@pytest.mark.slow
def test_quick_bench_times_every_extension(quick_report: tuple[str, dict]) -> None:
    from dqn_patrol.config import ALGOS
    from experiments.bench.extensions import BASE, EXTRA

    text, raw = quick_report
    ex = raw["extensions"]
    assert ex["presets"] == [*(f"algo={a}" for a in ALGOS), *EXTRA]
    assert {"algo=dqn", "algo=rainbow_lite", "agent.tau=0.005", "agent.max_grad_norm=10", "agent.loss=huber"} <= set(
        ex["presets"]
    )
    section = text[text.index("## 7. Cost of each DQN extension") :]
    rounds = raw["budget"]["ext_rounds"]
    for label in ex["presets"]:
        assert section.count(f"| `{label}` |") == 2, label  # the cost table and the hand vs autograd table
        for entry, arms in ((ex["single"], ("hand", "autograd")), (ex["batched"], ("hand",))):
            cost = entry["by_preset"][label]
            assert set(arms) <= set(cost)
            for arm in arms:
                assert len(cost[arm]["rounds_us"]) == rounds
                assert 0 < cost[arm]["replay_us"] < cost[arm]["us"] and cost[arm]["best_us"] <= cost[arm]["us"]
    assert ex["single"]["k"] == 1 and ex["batched"]["k"] == raw["budget"]["batched_k"]
    for entry in (ex["single"], ex["batched"]):
        assert entry["by_preset"][BASE]["hand"]["vs_base"] == 1.0
    assert ex["single"]["by_preset"][BASE]["autograd_vs_hand"] > 0


def test_learning_step_matches_the_loop_under_prioritized_replay() -> None:
    from dqn_patrol.config import compose_config
    from experiments.bench.learnstep import LearningStep, build_learner, fill, new_memory, replay_key

    cfg = compose_config(["algo=rainbow_lite", "agent.memory_size=64", "agent.batch_size=8"])
    assert replay_key(cfg.agent) != replay_key(compose_config(["agent.memory_size=64"]).agent)
    memory = new_memory(cfg, 2)
    obs = fill([memory], cfg, 2, 40)
    assert obs.shape == (2, memory.obs_dim) and len(memory) == 40
    step = LearningStep(cfg, memory, build_learner(cfg, 2))
    assert np.all(memory.priorities[:, :40] == 1.0)  # new transitions: the largest priority so far
    times = step()
    assert len(times) == 3 and min(times) >= 0
    assert step.learner.learn_steps == 1 and np.isfinite(step.last_loss)
    assert not np.all(memory.priorities[:, :40] == 1.0)  # the priorities of the slots learned from were updated


@pytest.mark.slow
def test_quick_bench_compares_with_sb3(quick_report: tuple[str, dict]) -> None:
    pytest.importorskip("stable_baselines3")
    text, raw = quick_report
    assert "Stable-Baselines3 DQN |" in text
    assert "ratio ours / SB3" in text
    assert "Goal: one agent at >= 10x SB3's env steps/s" in text
    assert "met** (" in text  # a verdict, met or not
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


def test_learning_step_flops_counts_the_products_by_hand() -> None:
    from experiments.bench.ceiling import learning_step_flops

    # Widths 3 -> 2 -> 1, one transition: each forward pass is 3*2 + 2*1 = 8 multiply-adds (Target_net on s',
    # Eval_net on s), dL/dW another 8, dL/dh of the hidden layer 2 (none for the input): 26, or 52 FLOP.
    assert learning_step_flops([(3, 2), (2, 1)], 1) == 52
    assert learning_step_flops([(3, 2), (2, 1)], 4) == 4 * 52  # every product is linear in the minibatch
    # The default net on ring30's observation, 79 -> 64 -> 64 -> 4, minibatch 32: a forward pass is
    # 5,056 + 4,096 + 256 = 9,408 multiply-adds a transition (x 3 products, x 32), dL/dh 4,096 + 256 (x 32).
    assert learning_step_flops([(79, 64), (64, 64), (64, 4)], 32) == 2_084_864


def test_goal_budget_splits_a_lockstep() -> None:
    from experiments.bench.ceiling import goal_budget

    g = goal_budget(k=32, goal_sps=320_000, rest_sps=640_000, greedy_s=10e-6, learn_every=5, learn_s=1e-3)
    assert g["lockstep_s"] == pytest.approx(100e-6)  # 32 agent steps at 320k/s
    assert g["rest_s"] == pytest.approx(50e-6)
    assert g["left_s"] == pytest.approx(40e-6)  # 100 - 50 - 10
    assert g["learn_allowed_s"] == pytest.approx(200e-6)  # one learning step per 5 locksteps
    assert g["speedup_needed"] == pytest.approx(5.0)
    tight = goal_budget(k=32, goal_sps=320_000, rest_sps=320_000, greedy_s=0, learn_every=5, learn_s=1)
    assert tight["learn_allowed_s"] == pytest.approx(0) and tight["speedup_needed"] == float("inf")


def test_goal_verdict() -> None:
    from experiments.bench.common import goal_verdict

    assert goal_verdict(10.0, 10.0).startswith("**met**") and goal_verdict(9.99, 10.0).startswith("**not met**")
    assert "no SB3" in goal_verdict(None, 10.0)


def test_learner_products_are_the_products_the_learner_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    from dqn_patrol.config import compose_config
    from dqn_patrol.dqn.learner import HandLearner
    from experiments.bench.learnstep import filled_step
    from experiments.bench.products import learner_products

    cfg = compose_config(["agent.memory_size=64", "agent.batch_size=8"])
    step, _ = filled_step(cfg, 3, 40)
    learner = step.learner
    assert isinstance(learner, HandLearner)
    step()  # the first step copies Target_net: a later one is the common case
    called: list[tuple[tuple[int, ...], tuple[int, ...], bool, bool]] = []
    matmul = np.matmul

    def recording(a: np.ndarray, b: np.ndarray, **kwargs: Any) -> np.ndarray:
        # the shapes, whether b is read as a (transposed) view, whether the product writes into a buffer
        called.append((a.shape, b.shape, b.flags.c_contiguous, "out" in kwargs))
        return matmul(a, b, **kwargs)

    monkeypatch.setattr(np, "matmul", recording)
    step()
    monkeypatch.undo()
    shapes = learner.layout.layers
    listed = [(a.shape, b.shape, b.flags.c_contiguous, o is not None) for a, b, o in learner_products(shapes, 3, 8)]
    assert called == listed  # the same products, in the same order and form
    assert len(listed) == 14 and sum(not b for *_, b in listed[:6]) == 6  # 6 forward products, none into a buffer
    assert [b_contiguous for _, _, b_contiguous, _ in listed].count(False) == 2  # dz W^T on W's transposed view
