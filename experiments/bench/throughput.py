"""Section 1 (and the process runs of sections 3 and 5): training processes, ours and SB3's, alternating."""

from __future__ import annotations

import importlib.util
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.bench.common import (
    HERE,
    LOG_OFF_ARGS,
    ROOT,
    SECTIONS,
    SINGLE_GOAL,
    Budget,
    fmt,
    goal_verdict,
    log,
    median,
    per_repeat,
    rate,
    table,
    train_overrides,
)

SB3_WORKER = HERE / "sb3_worker.py"
SUBPROCESS_TIMEOUT_S = 600


def run_child(cmd: list[str]) -> tuple[subprocess.CompletedProcess[str], float, float]:
    """Run ``cmd`` in the repository root; return it with its wall seconds and CPU seconds (user + sys).

    The CPU time (from getrusage of the waited-for children) hardly depends on what else shares the CPU, unlike
    the wall time, so it is the steadier measure on a busy machine.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return proc, wall, cpu


def run_train_cli(tmp: Path, prefix: str, overrides: list[str]) -> tuple[Path, str, float, float]:
    """One ``python -m dqn_patrol.train`` process in a new run dir under ``tmp``; raises if it fails.

    Returns the run dir, the command line (for messages), and the process's wall and CPU seconds.
    """
    run_dir = Path(tempfile.mkdtemp(prefix=prefix, dir=tmp))
    cmd = [sys.executable, "-m", "dqn_patrol.train", *overrides, f"hydra.run.dir={run_dir}"]
    proc, wall, cpu = run_child(cmd)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return run_dir, " ".join(cmd), wall, cpu


def run_ours(steps: int, seed: int, tmp: Path, *extra: str) -> dict[str, Any]:
    """One ``python -m dqn_patrol.train`` process; its metrics plus whole-process wall seconds."""
    run_dir, _, wall, cpu = run_train_cli(tmp, "ours-", train_overrides(steps, f"seed={seed}", *extra))
    metrics = json.loads((run_dir / "metrics.json").read_text())
    shutil.rmtree(run_dir, ignore_errors=True)
    op = float(metrics["operation_time_s"])
    n = int(metrics["env_steps"])
    return {
        "env_steps": n,
        "loop_s": op,
        "wall_s": wall,
        "cpu_s": cpu,
        "loop_sps": rate(n, op),
        "wall_sps": rate(n, wall),
    }


def sb3_available() -> bool:
    return importlib.util.find_spec("stable_baselines3") is not None


def run_sb3(steps: int, seed: int, tmp: Path) -> dict[str, Any]:
    """One ``sb3_worker.py`` process: ``model.learn`` seconds plus whole-process wall seconds."""
    out = tmp / f"sb3-{seed}-{time.monotonic_ns()}.json"
    cmd = [sys.executable, str(SB3_WORKER), "--steps", str(steps), "--seed", str(seed), "--out", str(out)]
    proc, wall, cpu = run_child(cmd)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    r: dict[str, Any] = json.loads(out.read_text())
    out.unlink()
    n = int(r["env_steps"])
    r.update(
        loop_s=r["learn_s"],
        wall_s=wall,
        cpu_s=cpu,
        loop_cpu_s=r["learn_cpu_s"],
        loop_sps=rate(n, r["learn_s"]),
        wall_sps=rate(n, wall),
        loop_cpu_sps=rate(n, r["learn_cpu_s"]),
    )
    return r


def run_batched(budget: Budget, tmp: Path, *, learning: bool = True) -> dict[str, Any]:
    """One ``python -m dqn_patrol.train train.num_seeds=K`` process; raises unless it writes K seed directories.

    ``learning=False`` moves ``agent.learn_start`` to the end of the budget: the same loop with no replay sample
    and no learning step, and so no greedy patrol (a check waits for a first learning step). What is left is
    the rest of the loop (acting, exploration, the env, replay writes, bookkeeping): a bound on what any
    learning step, however fast, would let the batch reach.
    """
    k = budget.batched_k
    extra = [] if learning else [f"agent.learn_start={budget.batched_steps}"]
    overrides = train_overrides(budget.batched_steps, f"train.num_seeds={k}", *extra)
    run_dir, cmd, wall, cpu = run_train_cli(tmp, "batched-", overrides)
    seed_files = [run_dir / f"seed{s}" / "metrics.json" for s in range(k)]
    if not all(f.exists() for f in seed_files):
        raise RuntimeError(f"{cmd} wrote no seed directories")
    ms = [json.loads(f.read_text()) for f in seed_files]
    shutil.rmtree(run_dir, ignore_errors=True)
    total = sum(int(m["env_steps"]) for m in ms)
    loop = sum(float(m["operation_time_s"]) for m in ms)  # each seed's share of the batch's wall time
    return {
        "agent_steps": total,
        "learn_steps": sum(int(m["total_training_steps"]) for m in ms),
        "loop_s": loop,
        "wall_s": wall,
        "cpu_s": cpu,
        "loop_sps": rate(total, loop),
        "wall_sps": rate(total, wall),
    }


def throughput(budget: Budget, tmp: Path) -> dict[str, Any]:
    """Sections 1, 3 and 5: ours (default logging), SB3, ours with logging off, the batched mode (K agents) and
    the batched mode without learning steps, alternating, in rotating order."""
    have_sb3 = sb3_available()
    kinds: list[tuple[str, Callable[[int], dict[str, Any]]]] = [
        ("ours", lambda seed: run_ours(budget.steps, seed, tmp)),
        ("ours_log_off", lambda seed: run_ours(budget.steps, seed, tmp, *LOG_OFF_ARGS)),
        ("batched", lambda seed: run_batched(budget, tmp)),  # section 3, side by side with SB3
        ("batched_no_learning", lambda seed: run_batched(budget, tmp, learning=False)),  # section 3's bound
    ]
    if have_sb3:
        kinds.insert(1, ("sb3", lambda seed: run_sb3(budget.steps, seed, tmp)))
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in kinds}
    for i in range(budget.repeats):
        order = kinds[i % len(kinds) :] + kinds[: i % len(kinds)]  # no kind always runs first (or last)
        for name, fn in order:
            r = fn(i)
            runs[name].append(r)
            log(
                f"repeat {i + 1}/{budget.repeats} {name}: {r['loop_sps']:,.0f} steps/s (loop), "
                f"{r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU"
            )
    return {"have_sb3": have_sb3, "runs": runs}


def summary(runs: list[dict[str, Any]]) -> dict[str, float]:
    out = {k: median([r[k] for r in runs]) for k in ("loop_sps", "wall_sps", "loop_s", "wall_s", "cpu_s")}
    out["best_loop_s"] = min(r["loop_s"] for r in runs)  # contention only ever adds time: the best run is the
    out["best_loop_sps"] = max(r["loop_sps"] for r in runs)  # least disturbed one
    return out


def sb3_sps(res: dict[str, Any]) -> float | None:
    """SB3's median loop steps/s (section 1), or None without SB3."""
    tp = res["throughput"]
    return summary(tp["runs"]["sb3"])["loop_sps"] if tp["have_sb3"] else None


def single_ratio(res: dict[str, Any]) -> float | None:
    """One agent's median loop steps/s over SB3's."""
    sb3 = sb3_sps(res)
    return None if sb3 is None else summary(res["throughput"]["runs"]["ours"])["loop_sps"] / sb3


SB3_SETTINGS = (
    "SB3 settings (experiments/bench/sb3_worker.py): `DQN('MlpPolicy', gym.make('dqn_patrol/PatrolRing-v0'), "
    "learning_rate=0.01, gamma=0.9, batch_size=32, buffer_size=20000, learning_starts=200, "
    "train_freq=(5, 'step'), gradient_steps=1, target_update_interval=1000, exploration_initial_eps=0.1, "
    "exploration_final_eps=0.1, max_grad_norm=1e10, policy_kwargs={net_arch: [64, 64], activation_fn: ReLU, "
    "optimizer_class: RMSprop, optimizer_kwargs: {alpha: 0.9}}, device='cpu', verbose=0)` and an empty "
    "Logger. It did N_UPDATES gradient steps per run (ours: one every 5 env steps after 200, the "
    "same count). Differences that do not change the cost per step much: SB3's loss is smooth L1 (Huber), ours "
    "the MSE of eq. (5) (`agent.loss=huber` is SB3's; section 7 gives its cost); SB3 still runs clip_grad_norm_ "
    "(never binding at 1e10; ours clips only with `agent.max_grad_norm`); target_update_interval "
    "is in env steps in SB3 (1000 = 200 learning steps x 5); SB3's env is gym.make's default (mu = 0, no "
    "mu schedule) wrapped in Monitor and DummyVecEnv, ours steps the env through the loop's one-row wrapper "
    "(SingleEnvRows) with the changeable-mu schedule; reward values do not change the env's cost."
)


def lines(res: dict[str, Any]) -> list[str]:
    b: Budget = res["budget"]
    tp = res["throughput"]
    ours = summary(tp["runs"]["ours"])
    out = [
        SECTIONS[1],
        "",
        f"Budget: {b.steps:,} env steps per run (`train.max_env_steps={b.steps} train.stop_on_loop=false`), "
        f"{b.repeats} repeats, ours and SB3 alternating (rotating order); medians. *Loop* = ours: "
        "`env_steps / operation_time_s` from metrics.json (the training loop alone); SB3: `env_steps / "
        "model.learn() wall time`; *best* = the fastest repeat (other processes only ever slow a run down). "
        "*Process* = env steps / wall time of the whole process (Python start, imports, setup, the loop, final "
        "greedy patrol and checkpoint for ours; model construction for SB3); process CPU = its user + sys "
        "seconds (getrusage).",
        "",
    ]

    def row(label: str, x: dict[str, float]) -> list[str]:
        return [
            label,
            fmt(x["loop_sps"]),
            fmt(x["best_loop_sps"]),
            fmt(x["loop_s"], 2),
            fmt(x["wall_sps"]),
            fmt(x["wall_s"], 2),
            fmt(x["cpu_s"], 2),
        ]

    rows = [row("dqn_patrol (`python -m dqn_patrol.train`)", ours)]
    if tp["have_sb3"]:
        sb3 = summary(tp["runs"]["sb3"])
        rows.append(row("Stable-Baselines3 DQN", sb3))
        rows.append(
            [
                "**ratio ours / SB3**",
                f"**{ours['loop_sps'] / sb3['loop_sps']:.2f}x**",
                f"**{ours['best_loop_sps'] / sb3['best_loop_sps']:.2f}x**",
                "",
                f"**{ours['wall_sps'] / sb3['wall_sps']:.2f}x**",
                "",
                "",
            ]
        )
    header = ["", "loop steps/s", "best loop steps/s", "loop s", "process steps/s", "process s", "process CPU s"]
    out += [*table(header, rows), ""]
    if not tp["have_sb3"]:
        out.append(
            "Stable-Baselines3: not available (stable-baselines3 is not installed: `pip install -e '.[bench]'`)."
        )
        return [*out, "", *_single_ceiling_lines(res)]
    ratios = [a["loop_sps"] / s["loop_sps"] for a, s in zip(tp["runs"]["ours"], tp["runs"]["sb3"], strict=True)]
    out += [
        "Per repeat (loop steps/s): ours "
        + per_repeat([r["loop_sps"] for r in tp["runs"]["ours"]])
        + "; SB3 "
        + per_repeat([r["loop_sps"] for r in tp["runs"]["sb3"]])
        + "; ratio in each repeat "
        + ", ".join(f"{x:.2f}x" for x in ratios)
        + ".",
        "",
        f"Goal: one agent at >= {SINGLE_GOAL:.0f}x SB3's env steps/s (median loop rates): "
        + goal_verdict(single_ratio(res), SINGLE_GOAL)
        + ".",
        "",
        *_single_ceiling_lines(res),
        SB3_SETTINGS.replace("N_UPDATES", f"{tp['runs']['sb3'][0]['n_updates']:,}"),
        "",
    ]
    return out


def _single_ceiling_lines(res: dict[str, Any]) -> list[str]:
    """One agent's arithmetic alone (``ceiling.py``, K = 1), and what the one-agent goal leaves the loop."""
    ce, sb3 = res.get("ceiling_single"), sb3_sps(res)
    if ce is None:
        return []
    ours = summary(res["throughput"]["runs"]["ours"])
    us = 1e6
    per_step = ce["k"] / ce["sps"]  # the arithmetic of one env step (the ceiling's own sum)
    line = (
        f"**Ceiling of one agent's arithmetic** (in one process, nothing else running, the fastest of "
        f"{len(ce['rounds'])} rounds): one replay sample + learning step takes {ce['learn_s'] * us:.0f} µs, one "
        f"acting forward {ce['act_s'] * us:.1f} µs. With a learning step every {ce['learn_every']} env steps, one "
        f"agent could not go faster than **{fmt(ce['sps'])} env steps/s** even if the env, the loop's Python, "
        f"logging and the greedy patrols cost nothing"
    )
    if sb3 is None:
        return [
            f"{line}; this arithmetic takes {per_step * us:.1f} µs an env step, the whole loop now "
            f"{us / ours['loop_sps']:.1f} µs.",
            "",
        ]
    goal_step = 1 / (SINGLE_GOAL * sb3)
    return [
        f"{line}: **{ce['sps'] / sb3:.1f}x** SB3. {SINGLE_GOAL:.0f}x SB3 allows {goal_step * us:.1f} µs an env "
        f"step; this arithmetic takes {per_step * us:.1f} µs of it ({per_step / goal_step:.0%}), and the whole "
        f"loop now {us / ours['loop_sps']:.1f} µs.",
        "",
    ]
