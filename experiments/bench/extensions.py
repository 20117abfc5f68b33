"""Section 7: one replay sample + learning step under each DQN extension, K = 1 and K agents, in-process."""

from __future__ import annotations

from typing import Any

import numpy as np

from experiments.bench.common import SECTIONS, Budget, fmt, log, median, per_repeat, table

BASE = "algo=dqn"
EXTRA = ("agent.tau=0.005", "agent.max_grad_norm=10", "agent.loss=huber")  # single options on top of algo=dqn
WARMUP = 3  # untimed calls per arm (the first ones allocate, and the torch path imports lazily)
ARMS = ("hand", "autograd")
PARTS = ("sample", "learn", "priorities")  # what LearningStep times, in its order


def presets() -> list[str]:
    """Every preset of ``conf/algo/`` and the single options, as the override that selects it."""
    from dqn_patrol.config import ALGOS

    return [*(f"algo={name}" for name in ALGOS), *EXTRA]


def _stats(rounds: dict[str, list[float]]) -> dict[str, Any]:
    """Per-call microseconds of one arm: medians over the rounds, the best round and the rounds themselves."""
    total = rounds["total"]
    return {
        "us": median(total),
        "best_us": min(total),
        "replay_us": median([s + p for s, p in zip(rounds["sample"], rounds["priorities"], strict=True)]),
        "learn_us": median(rounds["learn"]),
        "rounds_us": total,
    }


def measure(budget: Budget, k: int, calls: int, *, autograd: bool) -> dict[str, Any]:
    """The presets at K = ``k``: each its own learner; presets whose memories would be alike share one."""
    from dqn_patrol.config import compose_config
    from dqn_patrol.dqn.learner import flush_denormals
    from experiments.bench.learnstep import LearningStep, build_learner, fill, new_memory, replay_key

    labels = presets()
    cfgs = {label: compose_config([label]) for label in labels}
    memories = {}
    for cfg in cfgs.values():
        if replay_key(cfg.agent) not in memories:
            memories[replay_key(cfg.agent)] = new_memory(cfg, k)
    base = cfgs[BASE]
    fill(memories.values(), base, k, min(base.agent.memory_size, budget.batched_steps))
    steps: dict[tuple[str, str], LearningStep] = {}
    for label, cfg in cfgs.items():
        memory = memories[replay_key(cfg.agent)]
        steps[label, "hand"] = LearningStep(cfg, memory, build_learner(cfg, k))
        if autograd:
            torch_cfg = compose_config([label, "agent.autograd=true"])
            steps[label, "autograd"] = LearningStep(torch_cfg, memory, build_learner(torch_cfg, k))
    order = list(steps)
    rounds: dict[tuple[str, str], dict[str, list[float]]] = {arm: {n: [] for n in (*PARTS, "total")} for arm in order}
    with flush_denormals():  # as the loop runs
        for step in steps.values():
            for _ in range(WARMUP):
                step()
        for r in range(budget.ext_rounds):
            for which in order[r % len(order) :] + order[: r % len(order)]:  # no preset always first
                sums = np.zeros(len(PARTS))
                for _ in range(calls):
                    sums += steps[which]()
                per_call = sums / calls * 1e6
                for name, us in zip(PARTS, per_call.tolist(), strict=True):
                    rounds[which][name].append(us)
                rounds[which]["total"].append(float(per_call.sum()))
    by_preset: dict[str, dict[str, Any]] = {}
    base_rounds = rounds[BASE, "hand"]["total"]
    for label in labels:
        entry = by_preset.setdefault(label, {})
        for arm in ARMS:
            if (label, arm) not in rounds:
                continue
            s = _stats(rounds[label, arm])
            s["vs_base"] = median([x / b for x, b in zip(s["rounds_us"], base_rounds, strict=True)])
            s["finite"] = bool(np.isfinite(steps[label, arm].last_loss))
            entry[arm] = s
        if autograd:
            hand, torch_rounds = rounds[label, "hand"]["total"], rounds[label, "autograd"]["total"]
            entry["autograd_vs_hand"] = median([t / h for t, h in zip(torch_rounds, hand, strict=True)])
    log(f"extensions K={k}: " + ", ".join(f"{label} {by_preset[label]['hand']['us']:.0f} µs" for label in labels))
    fill_n = min(base.agent.memory_size, budget.batched_steps)
    return {"k": k, "calls": calls, "fill": fill_n, "by_preset": by_preset}


def extension_costs(budget: Budget) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    single = measure(budget, 1, budget.ext_calls, autograd=True)
    batched = measure(budget, budget.batched_k, budget.ext_calls_batched, autograd=False)
    return {"presets": presets(), "single": single, "batched": batched}


def lines(res: dict[str, Any]) -> list[str]:
    ex = res["extensions"]
    b: Budget = res["budget"]
    one, many = ex["single"], ex["batched"]
    k, p1, pk = many["k"], one["by_preset"], many["by_preset"]

    def cells(entry: dict[str, Any]) -> list[str]:
        return [fmt(entry["us"]), fmt(entry["best_us"]), f"{entry['vs_base']:.2f}x", fmt(entry["replay_us"])]

    rows = [[f"`{label}`", *cells(p1[label]["hand"]), *cells(pk[label]["hand"])] for label in ex["presets"]]
    header = ["extension", "K = 1 µs", "best", "vs dqn", "of which replay µs"]
    header += [f"K = {k} µs (all {k})", "best", "vs dqn", "of which replay µs"]
    torch_rows = [
        [
            f"`{label}`",
            fmt(p1[label]["hand"]["us"]),
            fmt(p1[label]["autograd"]["us"]),
            f"{p1[label]['autograd_vs_hand']:.2f}x",
        ]
        for label in ex["presets"]
    ]
    out = [
        SECTIONS[7],
        "",
        "Each preset of `conf/algo/` and three single options on top of the default, each by its override: one "
        "replay sample + learning step as the loop runs it (`replay.sample`, `learner.learn`, and "
        "`replay.update_priorities` under prioritized replay), in this process, on a memory holding "
        f"{one['fill']:,} real transitions per agent (random actions; presets whose memories would be alike "
        f"share one). The presets alternate in {b.ext_rounds} rounds (rotating order) of {one['calls']} calls at "
        f"K = 1 and {many['calls']} at K = {k} (one stacked call for all {k} agents); µs per call, median of the "
        "rounds, the best round, and *vs dqn* = the median of the per-round ratios to `algo=dqn`. *Replay* = the "
        "sample plus the priority update; the rest is `learner.learn`.",
        "",
        *table(header, rows),
        "",
        f"Per round, `{BASE}` (µs): K = 1 {per_repeat(p1[BASE]['hand']['rounds_us'])}; "
        f"K = {k} {per_repeat(pk[BASE]['hand']['rounds_us'])}.",
        "",
        "K = 1, the hand-written numpy learner (`HandLearner`, the default on the CPU) against the torch-autograd "
        "twin (`agent.autograd=true`, `TorchLearner`), the same rounds, µs per sample + learning step (medians; "
        "the ratio is the median of the per-round ratios):",
        "",
        *table(["extension", "hand µs", "autograd µs", "autograd / hand"], torch_rows),
        "",
    ]
    diverged = [
        f"`{label}` ({arm}, K = {entry['k']})"
        for entry in (one, many)
        for label, arms in entry["by_preset"].items()
        for arm, s in arms.items()
        if arm in ARMS and not s["finite"]
    ]
    if diverged:
        out += ["Losses no longer finite by the end of the timing (non-finite arithmetic): " + ", ".join(diverged), ""]
    return out
