"""What every section of the bench shares: budgets, goals, section titles, formatting, a timing wrapper."""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
LOG_OFF = 10**9  # train.log_every larger than any run's learning steps: TensorBoard gets no scalar at all
LOG_OFF_ARGS = (f"train.log_every={LOG_OFF}", f"train.log_stats_every={LOG_OFF}")
LOGGING_TARGET_PCT = 5.0
SINGLE_GOAL = 10.0  # one agent at >= 10x SB3's env steps/s (median)
BATCHED_GOAL = 25.0  # K = 32 agents at >= 25x SB3's env steps/s in aggregate
GOAL_K = 32  # the K the batched goal is stated for

# Section titles: tests/test_bench.py checks that each is in results.md.
SECTIONS = (
    "## Machine",
    "## 1. Training throughput: dqn_patrol vs Stable-Baselines3 DQN",
    "## 2. The environment alone (random actions)",
    "## 3. Batched mode (train.num_seeds=K)",
    "## 4. Where the time goes (cProfile)",
    "## 5. TensorBoard logging cost",
    "## 6. Replay memory footprint",
    "## 7. Cost of each DQN extension per learning step",
    "## 8. Periodic checkpoints",
    "## 9. The learning step's matrix products alone",
)


@dataclasses.dataclass(frozen=True)
class Budget:
    steps: int  # env steps of each training run (ours and SB3)
    repeats: int  # alternating repeats of ours / SB3 / ours with logging off / batched (with and without learning)
    env_steps: int  # random-action env steps per env measurement
    env_repeats: int
    batched_k: int  # agents of the batched run
    batched_steps: int  # env steps of each batched agent (and the transitions in the in-process memories)
    profile_steps: int
    ext_rounds: int  # section 7: rounds over the presets
    ext_calls: int  # section 7: learning steps per preset per round, K = 1
    ext_calls_batched: int  # the same at K = batched_k


FULL = Budget(
    steps=20000,
    repeats=7,
    env_steps=50000,
    env_repeats=3,
    batched_k=32,
    batched_steps=20000,  # the single runs' budget, per agent
    profile_steps=20000,
    ext_rounds=7,
    ext_calls=200,
    ext_calls_batched=20,
)
QUICK = Budget(
    steps=600,
    repeats=1,
    env_steps=2000,
    env_repeats=1,
    batched_k=4,
    batched_steps=300,
    profile_steps=600,
    ext_rounds=2,
    ext_calls=5,
    ext_calls_batched=2,
)


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def fmt(x: float | None, digits: int = 0) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:,.{digits}f}"


def rate(n: float, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("nan")


def train_overrides(steps: int, *extra: str) -> list[str]:
    return [f"train.max_env_steps={steps}", "train.stop_on_loop=false", "train.progress=false", *extra]


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def per_repeat(xs: Sequence[float], digits: int = 0) -> str:
    return ", ".join(fmt(x, digits) for x in xs)


def goal_verdict(ratio: float | None, goal: float) -> str:
    if ratio is None or not np.isfinite(ratio):
        return "no verdict (no SB3 figure)"
    return f"**{'met' if ratio >= goal else 'not met'}** ({ratio:.1f}x against >= {goal:.0f}x)"


def timed(fn: Callable[..., Any], totals: dict[str, float], name: str) -> Callable[..., Any]:
    """``fn`` with its wall seconds added to ``totals[name]`` on every call."""
    clock = time.perf_counter

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += clock() - t0

    return wrapper
