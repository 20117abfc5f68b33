"""Section 5: what TensorBoard logging costs the training loop, measured four ways."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from experiments.bench.breakdown import LOGGING
from experiments.bench.common import (
    LOG_OFF,
    LOG_OFF_ARGS,
    LOGGING_TARGET_PCT,
    SECTIONS,
    Budget,
    fmt,
    log,
    median,
    table,
    train_overrides,
)
from experiments.bench.throughput import summary

LOG_TAGS = ("loss", "episode_reward", "episode_length", "epsilon_random", "mu", "segment", "episode")


def log_point_cost(points: int, tmp: Path) -> dict[str, float]:
    """CPU and wall seconds of one TensorBoard point as ``log_learn`` writes it (7 scalars).

    Measured with process_time(), which counts every thread of this process, so the event writer's background
    thread (serialising, CRC, file writes) is included; ``close()`` drains its queue inside the measurement.
    """
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(Path(tempfile.mkdtemp(prefix="tb-", dir=tmp))))
    writer.add_scalar("train/warmup", 0.0, 0)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for i in range(1, points + 1):
        for tag in LOG_TAGS:
            writer.add_scalar(f"train/{tag}", float(i), i)
    writer.close()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {"points": points, "cpu_s_per_point": cpu / points, "wall_s_per_point": wall / points}


def logging_ab(budget: Budget, tmp: Path) -> dict[str, Any]:
    """The training loop with logging on and off, in this process, alternating, the same seed in each pair.

    One process removes the start-up noise of separate processes; a warm-up run that writes a point first
    imports everything, so neither arm pays an import. The paired differences then leave mostly the cost of
    logging, the writer's background thread included (it shares the GIL with the loop).
    """
    from dqn_patrol.config import compose_config
    from dqn_patrol.train import train

    def loop_s(seed: int, *extra: str) -> float:
        cfg = compose_config(train_overrides(budget.steps, f"seed={seed}", *extra))
        return float(train(cfg, Path(tempfile.mkdtemp(prefix="logab-", dir=tmp)))[0]["operation_time_s"])

    loop_s(0, f"train.max_env_steps={min(budget.steps, 2000)}", "train.log_every=1")  # warm-up, writes points
    on: list[float] = []
    off: list[float] = []
    for i in range(2 * budget.repeats):  # twice the repeats of section 1: pairs are cheap, the effect small
        arms = [(on, ()), (off, LOG_OFF_ARGS)]
        for times, extra in arms if i % 2 == 0 else arms[::-1]:
            times.append(loop_s(i, *extra))
    diffs = [(a - b) / b * 100 for a, b in zip(on, off, strict=True)]
    log(f"logging A/B in-process: median paired difference {median(diffs):+.1f}%")
    return {"on_s": on, "off_s": off, "diffs_pct": diffs}


def _pct(x: float, base: float) -> float:
    return (x - base) / base * 100 if base > 0 else float("nan")


def lines(res: dict[str, Any]) -> list[str]:
    b: Budget = res["budget"]
    runs = res["throughput"]["runs"]
    ours, off = summary(runs["ours"]), summary(runs["ours_log_off"])
    pr = res["profile"]
    direct, d_loop = pr["direct"], pr["direct"]["loop_s"]
    diffs = [_pct(a["loop_s"], c["loop_s"]) for a, c in zip(runs["ours"], runs["ours_log_off"], strict=True)]
    lp, ab = res["log_point"], res["log_ab"]
    stats_every = pr.get("log_stats_every", pr["log_every"])
    # the scalars a run writes at the defaults: the loss every log_every, six more every log_stats_every
    n_scalars = pr["learn_steps"] // pr["log_every"] + (len(LOG_TAGS) - 1) * (pr["learn_steps"] // stats_every)
    n_points = n_scalars / len(LOG_TAGS)  # in units of the micro-benchmark's point of 7 scalars
    micro_overhead = n_points * lp["cpu_s_per_point"] / d_loop * 100
    direct_overhead = direct["parts"][LOGGING] / max(d_loop - direct["parts"][LOGGING], 1e-9) * 100
    ab_overhead = median(ab["diffs_pct"])
    verdict = "within" if max(direct_overhead, micro_overhead, ab_overhead) <= LOGGING_TARGET_PCT else "**over**"
    every = pr["log_every"]
    rows = [
        [
            f"default (log_every={every}, log_stats_every={stats_every})",
            fmt(ours["loop_s"], 3),
            fmt(ours["best_loop_s"], 3),
            fmt(ours["loop_sps"]),
            fmt(ours["wall_s"], 2),
        ],
        ["off", fmt(off["loop_s"], 3), fmt(off["best_loop_s"], 3), fmt(off["loop_sps"]), fmt(off["wall_s"], 2)],
    ]
    return [
        SECTIONS[5],
        "",
        f"The same budget ({b.steps:,} env steps, {b.repeats} repeats, alternating with the runs above), "
        f"the defaults `train.log_every={every}` (the loss every {every} learning steps) and "
        f"`train.log_stats_every={stats_every}` (six more scalars every {stats_every}) against both at "
        f"{LOG_OFF} (no scalar written; the SummaryWriter is still opened and closed); medians:",
        "",
        *table(["logging", "loop s", "best loop s", "loop steps/s", "process s"], rows),
        "",
        "Overhead of TensorBoard logging, six ways:",
        "",
        f"- loop wall time, default vs off, medians: **{_pct(ours['loop_s'], off['loop_s']):+.1f}%** (per repeat: "
        + ", ".join(f"{d:+.1f}%" for d in diffs)
        + f"; median of these paired differences {median(diffs):+.1f}%);",
        f"- the same, best repeat of each: **{_pct(ours['best_loop_s'], off['best_loop_s']):+.1f}%**;",
        f"- process CPU time (user + sys, all threads, set-up included), default vs off, medians: "
        f"**{_pct(ours['cpu_s'], off['cpu_s']):+.1f}%**;",
        f"- direct timing of `log_learn` in the run of section 4: **{direct_overhead:.1f}%** of the rest "
        f"of the loop ({direct['parts'][LOGGING] * 1e3:.0f} ms in {d_loop:.2f} s);",
        f"- a micro-benchmark of one log point (7 `add_scalar` calls, {lp['points']:,} points, process CPU time "
        f"with the writer's background thread and the final flush): {lp['cpu_s_per_point'] * 1e6:.0f} µs CPU "
        f"({lp['wall_s_per_point'] * 1e6:.0f} µs wall) per point; a run of {pr['learn_steps']:,} learning steps "
        f"writes {n_scalars} scalars ({n_points:.0f} points' worth): **{micro_overhead:.1f}%** of the loop above;",
        f"- in one process, on and off alternating with the same seed in each pair ({len(ab['diffs_pct'])} "
        f"pairs, after a warm-up): median of the paired differences **{ab_overhead:+.1f}%** (per pair: "
        + ", ".join(f"{d:+.1f}%" for d in ab["diffs_pct"])
        + f"; best of each arm {_pct(min(ab['on_s']), min(ab['off_s'])):+.1f}%).",
        "",
        "The comparisons between processes include everything logging costs, but on a shared CPU their "
        "run-to-run noise (see the per-repeat figures) is larger than the effect; the direct timing (main "
        "thread), the micro-benchmark (all threads) and the in-process pairs measure the cost itself. Verdict "
        f"from those three: {verdict} the {LOGGING_TARGET_PCT:.0f}% target.",
        "",
    ]
