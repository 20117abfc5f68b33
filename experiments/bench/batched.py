"""Section 3's report: the batched mode against one agent and SB3, its arithmetic's ceiling, where its time goes
and what the batched goal would take (the measures: ``throughput.py``, ``ceiling.py``, ``breakdown.py``)."""

from __future__ import annotations

from typing import Any

from experiments.bench.breakdown import GREEDY_CHECKS
from experiments.bench.ceiling import goal_budget
from experiments.bench.common import (
    BATCHED_GOAL,
    GOAL_K,
    SECTIONS,
    SINGLE_GOAL,
    Budget,
    fmt,
    goal_verdict,
    median,
    per_repeat,
    table,
)
from experiments.bench.throughput import sb3_sps, single_ratio, summary


def batched_ratio(res: dict[str, Any]) -> float | None:
    sb3 = sb3_sps(res)
    agg = median([r["loop_sps"] for r in res["throughput"]["runs"]["batched"]])
    return None if sb3 is None else agg / sb3


def lines(res: dict[str, Any]) -> list[str]:
    b: Budget = res["budget"]
    runs = res["throughput"]["runs"]
    ours = summary(runs["ours"])
    bt, k = runs["batched"], b.batched_k
    sb3 = sb3_sps(res)
    agg = median([r["loop_sps"] for r in bt])
    out = [
        SECTIONS[3],
        "",
        f"`python -m dqn_patrol.train train.num_seeds={k} train.max_env_steps={b.batched_steps} "
        f"train.stop_on_loop=false`, in the rotation of section 1 ({len(bt)} repeats), medians: aggregate "
        f"**{fmt(agg)} env steps/s** (all {k} agents; loop time = the sum of the seeds' operation_time_s, their "
        f"shares of the batch's wall time; best repeat {fmt(max(r['loop_sps'] for r in bt))}), "
        f"{fmt(median([r['wall_sps'] for r in bt]))} over the whole process; "
        f"{agg / ours['loop_sps']:.1f}x one agent's {fmt(ours['loop_sps'])}.",
        "",
        "Per repeat (aggregate loop steps/s): " + per_repeat([r["loop_sps"] for r in bt]) + ".",
    ]
    if sb3 is not None:
        scope = "" if k == GOAL_K else f"; the goal is stated for K = {GOAL_K}, this run has K = {k}"
        out += [
            "",
            f"Against SB3 (one agent, section 1): **{agg / sb3:.1f}x** in aggregate (per repeat against SB3's "
            "median: " + ", ".join(f"{r['loop_sps'] / sb3:.1f}x" for r in bt) + "). "
            f"Goal: K = {GOAL_K} agents at >= {BATCHED_GOAL:.0f}x SB3 in aggregate: "
            + goal_verdict(batched_ratio(res), BATCHED_GOAL)
            + f"{scope}. One agent alone: {goal_verdict(single_ratio(res), SINGLE_GOAL)} (section 1).",
        ]
    out += _ceiling_lines(res, sb3)
    out += _breakdown_lines(res["batched_breakdown"])
    out += [*_goal_lines(res, sb3), ""]
    return out


def _ceiling_lines(res: dict[str, Any], sb3: float | None) -> list[str]:
    ce = res["ceiling"]
    out = [
        "",
        f"**Ceiling of the arithmetic** (K = {ce['k']}, in one process, nothing else running, the fastest of "
        f"{len(ce['rounds'])} rounds): one stacked replay sample + learning step takes {ce['learn_s'] * 1e3:.2f} ms, "
        f"one stacked acting forward {ce['act_s'] * 1e6:.0f} µs. With a learning step every {ce['learn_every']} env "
        f"steps, K agents could not go faster than **{fmt(ce['sps'])} aggregate env steps/s** even if the env, the "
        f"loop's Python, logging and the greedy patrols cost nothing ({fmt(ce['learn_only_sps'])} from the "
        "learning step alone).",
    ]
    if sb3 is not None:
        out.append(
            f"That is **{ce['sps'] / sb3:.1f}x** SB3 ({ce['learn_only_sps'] / sb3:.1f}x from the learning "
            "step alone): the bound on the batched ratio on this machine, with one core doing the arithmetic."
        )
    out += [
        f"Of that step (the sample gathers {ce['k']} x {ce['batch_size']} random rows): "
        + ", ".join(f"{name} {t * 1e3:.2f} ms" for name, t in ce["parts_s"].items())
        + ".",
        "",
    ]
    return out


def _breakdown_lines(bd: dict[str, Any]) -> list[str]:
    per_step = bd["loop_s"] / bd["steps"]
    rows = [
        [name, f"{t / bd['loop_s']:.1%}", f"{t / bd['steps'] * 1e6:.1f}"]
        for name, t in sorted(bd["parts"].items(), key=lambda kv: -kv[1])
        if t  # a component the run never called (checkpoints, priorities without PER) has no row
    ]
    return [
        f"Where a batched run's time goes: one in-process run of K = {bd['k']} agents for {bd['steps']:,} env "
        f"steps with perf_counter wrappers round the loop's calls (as section 4 does for one agent): loop "
        f"{bd['loop_s']:.2f} s, **{per_step * 1e6:.0f} µs per lockstep** of the {bd['k']} agents "
        f"({fmt(bd['k'] / per_step)} aggregate env steps/s).",
        "",
        *table(["component", "share of loop", "µs per lockstep"], rows),
        "",
    ]


def _goal_lines(res: dict[str, Any], sb3: float | None) -> list[str]:
    """What the batched goal would leave the learning step, against the hardware's floor."""
    ce, bd, runs = res["ceiling"], res["batched_breakdown"], res["throughput"]["runs"]
    rest = median([r["loop_sps"] for r in runs["batched_no_learning"]])
    k, us = ce["k"], 1e6
    floor_s = ce["flops"] / ce["matmul_peak"]
    head = [
        f"**What {BATCHED_GOAL:.0f}x at K = {k} would take.** The same batched command with "
        f"`agent.learn_start={res['budget'].batched_steps}` (no replay sample, no learning step, and so no greedy "
        f"patrol), in the rotation of section 1: {fmt(rest)} aggregate env steps/s, median of "
        f"{len(runs['batched_no_learning'])} (per repeat: "
        + per_repeat([r["loop_sps"] for r in runs["batched_no_learning"]])
        + f"). The K agents' matrix products of one learning step (forward passes of eqs. 4 and 5, the gradient of "
        f"eq. 5) are {ce['flops'] / 1e6:.1f} MFLOP; this core multiplies float32 matrices at "
        f"{ce['matmul_peak'] / 1e9:.0f} GFLOP/s at best (torch, one thread, 1024 x 1024), so they need "
        f"{floor_s * us:.0f} µs however they are written.",
        "",
    ]
    if sb3 is None:
        return [*head, "(The budget needs SB3's figure: install the bench extra.)"]
    g = goal_budget(
        k=k,
        goal_sps=BATCHED_GOAL * sb3,
        rest_sps=rest,
        greedy_s=bd["parts"][GREEDY_CHECKS] / bd["steps"],
        learn_every=ce["learn_every"],
        learn_s=ce["learn_s"],
    )
    rows = [
        [
            f"one lockstep at {BATCHED_GOAL:.0f}x SB3 ({fmt(BATCHED_GOAL * sb3)} aggregate steps/s)",
            f"{g['lockstep_s'] * us:.0f}",
        ],
        ["the loop without learning (above)", f"{g['rest_s'] * us:.0f}"],
        ["greedy patrol checks (the breakdown above)", f"{g['greedy_s'] * us:.0f}"],
        ["left for the sample + learning step, per lockstep", f"{g['left_s'] * us:.0f}"],
        [f"... per stacked learning step (x {ce['learn_every']})", f"{g['learn_allowed_s'] * us:.0f}"],
        ["the stacked sample + learning step now (ceiling above)", f"{ce['learn_s'] * us:.0f}"],
        ["its matrix products alone at this core's peak", f"{floor_s * us:.0f}"],
    ]
    if g["left_s"] <= 0:
        verdict = "the loop without learning already takes more than the whole lockstep allows"
    elif g["learn_allowed_s"] < floor_s:
        verdict = (
            "the learning step would have to take less than its matrix products need at this core's peak rate, "
            "with no bias adds, ReLUs, optimizer or sample at all: with the rest of the loop as it is, not "
            "reachable on one core however the learning step is written"
        )
    elif g["speedup_needed"] <= 1:
        verdict = (
            f"the learning step as it is fits ({g['learn_allowed_s'] / ce['learn_s']:.1f}x the time it takes now, "
            "in the arithmetic's best case); what is missing, if the goal is not met, is in the rest of the loop"
        )
    else:
        verdict = (
            f"the learning step would have to be {g['speedup_needed']:.1f}x faster than now, its matrix products "
            f"then filling {floor_s / g['learn_allowed_s']:.0%} of it at this core's peak"
        )
    return [*head, *table(["per lockstep of the K agents", "µs"], rows), "", f"Verdict: {verdict}."]
