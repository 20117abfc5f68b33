"""The Markdown report: a header with the speed goals' verdicts, then each section's lines from its module."""

from __future__ import annotations

from typing import Any

from experiments.bench import (
    batched,
    checkpoints,
    env_alone,
    extensions,
    footprint,
    logcost,
    machine,
    products,
    profiling,
    throughput,
)
from experiments.bench.common import BATCHED_GOAL, GOAL_K, SINGLE_GOAL, goal_verdict


def header(res: dict[str, Any]) -> list[str]:
    m, k = res["machine"], res["budget"].batched_k
    scope = "" if k == GOAL_K else f"; this run has K = {k}"
    return [
        "# dqn_patrol benchmark (`make bench`)",
        "",
        f"Written by `python -m experiments.bench.run{' --quick' if res['quick'] else ''}` in {res['elapsed_s']:.0f} s"
        f" on {m['date']}."
        + (" **Quick smoke mode: tiny budgets, one repeat; the numbers mean nothing.**" if res["quick"] else ""),
        "",
        f"Speed goals: one agent at >= {SINGLE_GOAL:.0f}x SB3's env steps/s (median, section 1): "
        + goal_verdict(throughput.single_ratio(res), SINGLE_GOAL)
        + f"; K = {GOAL_K} agents at >= {BATCHED_GOAL:.0f}x SB3 in aggregate (median, section 3{scope}): "
        + goal_verdict(batched.batched_ratio(res), BATCHED_GOAL)
        + ".",
        "",
    ]


SECTION_LINES = (
    machine.lines,
    throughput.lines,
    env_alone.lines,
    batched.lines,
    profiling.lines,
    logcost.lines,
    footprint.lines,
    extensions.lines,
    checkpoints.lines,
    products.lines,
)


def report(res: dict[str, Any]) -> str:
    out = header(res)
    for section in SECTION_LINES:
        out += section(res)
    return "\n".join(out)
