"""``make bench``: how fast dqn_patrol trains, against Stable-Baselines3 DQN, and where its time goes.

``python -m experiments.bench.run [--quick] [--out FILE]`` prints a Markdown report and writes it to
``experiments/bench/results.md`` (and the raw numbers to ``results.json`` beside it):

1. env steps per second of ``python -m dqn_patrol.train`` on a fixed budget (``env_steps / operation_time_s``
   from metrics.json, the training loop alone, and over the whole process's wall time) against SB3 DQN with the
   same hyperparameters on our registered env (``sb3_worker.py``; ``model.learn`` wall time and whole process),
   alternating the two, several repeats, medians and the ratio ours/SB3;
2. the env alone with random actions: the ceiling of the whole loop;
3. the batched mode ``train.num_seeds=K`` (aggregate env steps per second, in the same rotation as 1), and the
   ceiling of its arithmetic alone (the stacked learning step and acting forward, in-process);
4. a cProfile of one in-process training run, summarised by component;
5. the TensorBoard logging cost: the same budget with the default ``train.log_every`` and with logging off
   (between processes and, paired, in one process), timed directly and by a micro-benchmark;
6. the replay memory footprint.

Every run is a fresh process (or, for the profile, a fresh Trainer) in a temporary directory, deleted after.
``--quick`` is a smoke mode (tiny budgets, one repeat) for tests; its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import importlib.util
import json
import os
import platform
import pstats
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
SB3_WORKER = HERE / "sb3_worker.py"
DEFAULT_OUT = HERE / "results.md"
LOG_OFF = 10**9  # train.log_every larger than any run's learning steps: TensorBoard gets no scalar at all
LOGGING_TARGET_PCT = 5.0
BATCHED_GOAL = 50.0  # issue 5: K = 32 agents at 50x SB3's env steps/s in aggregate
SUBPROCESS_TIMEOUT_S = 600

# Section titles: tests/test_bench.py checks that each is in results.md.
SECTIONS = (
    "## Machine",
    "## 1. Training throughput: dqn_patrol vs Stable-Baselines3 DQN",
    "## 2. The environment alone (random actions)",
    "## 3. Batched mode (train.num_seeds=K)",
    "## 4. Where the time goes (cProfile)",
    "## 5. TensorBoard logging cost",
    "## 6. Replay memory footprint",
)


@dataclasses.dataclass(frozen=True)
class Budget:
    steps: int  # env steps of each training run (ours and SB3)
    repeats: int  # alternating repeats of ours / SB3 / ours with logging off / batched (with and without learning)
    env_steps: int  # random-action env steps per env measurement
    env_repeats: int
    batched_k: int  # agents of the batched run
    batched_steps: int  # env steps of each batched agent
    profile_steps: int


FULL = Budget(
    steps=20000,
    repeats=7,
    env_steps=50000,
    env_repeats=3,
    batched_k=32,
    batched_steps=20000,  # the single runs' budget, per agent
    profile_steps=20000,
)
QUICK = Budget(
    steps=600,
    repeats=1,
    env_steps=2000,
    env_repeats=1,
    batched_k=4,
    batched_steps=300,
    profile_steps=600,
)


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def fmt(x: float | None, digits: int = 0) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:,.{digits}f}"


def train_overrides(steps: int, *extra: str) -> list[str]:
    return [f"train.max_env_steps={steps}", "train.stop_on_loop=false", "train.progress=false", *extra]


# ------------------------------------------------------------------------------------------------ runs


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


def _rate(n: float, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("nan")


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
        "loop_sps": _rate(n, op),
        "wall_sps": _rate(n, wall),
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
        loop_sps=_rate(n, r["learn_s"]),
        wall_sps=_rate(n, wall),
        loop_cpu_sps=_rate(n, r["learn_cpu_s"]),
    )
    return r


def throughput(budget: Budget, tmp: Path) -> dict[str, Any]:
    """Sections 1, 3 and 5: ours (default logging), SB3, ours with logging off, the batched mode (K agents) and
    the batched mode without learning steps, alternating, in rotating order."""
    have_sb3 = sb3_available()
    kinds: list[tuple[str, Callable[[int], dict[str, Any]]]] = [
        ("ours", lambda seed: run_ours(budget.steps, seed, tmp)),
        ("ours_log_off", lambda seed: run_ours(budget.steps, seed, tmp, f"train.log_every={LOG_OFF}")),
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


# ---------------------------------------------------------------------------------------- env ceiling


def env_rate(env: Any, n: int, seed: int) -> float:
    """Env steps per second with uniform random actions (drawn up front), resetting on every episode end."""
    actions = np.random.default_rng(seed).integers(0, int(env.action_space.n), size=n).tolist()
    env.reset(seed=seed)
    started = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return n / (time.perf_counter() - started)


def env_ceiling(budget: Budget) -> dict[str, Any]:
    import gymnasium as gym

    from dqn_patrol import ENV_ID
    from dqn_patrol.config import compose_config
    from dqn_patrol.train import make_env

    raw = make_env(compose_config([]))  # exactly the env the Trainer steps (no wrappers)
    made = gym.make(ENV_ID)  # what SB3 gets: gym.make's PassiveEnvChecker + OrderEnforcing wrappers
    rates: dict[str, list[float]] = {"raw": [], "gym_make": []}
    for i in range(budget.env_repeats):
        rates["raw"].append(env_rate(raw, budget.env_steps, i))
        rates["gym_make"].append(env_rate(made, budget.env_steps, i))
    log(f"env alone: {median(rates['raw']):,.0f} steps/s (raw), {median(rates['gym_make']):,.0f} (gym.make)")
    return {"raw_sps": median(rates["raw"]), "gym_make_sps": median(rates["gym_make"]), "rates": rates}


# -------------------------------------------------------------------------------------------- batched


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
    return {**_batched_run(ms, wall), "cpu_s": cpu}


def _batched_run(ms: list[dict[str, Any]], wall: float) -> dict[str, float]:
    total = sum(int(m["env_steps"]) for m in ms)
    loop = sum(float(m["operation_time_s"]) for m in ms)  # each seed's share of the batch's wall time
    return {
        "agent_steps": total,
        "learn_steps": sum(int(m["total_training_steps"]) for m in ms),
        "loop_s": loop,
        "wall_s": wall,
        "loop_sps": total / loop,
        "wall_sps": total / wall,
    }


def goal_budget(
    *,
    k: int,
    goal_sps: float,
    rest_sps: float,
    greedy_s: float,
    learn_every: int,
    learn_s: float,
) -> dict[str, float]:
    """What an aggregate rate of ``goal_sps`` leaves the K agents' replay sample + learning step (seconds).

    One lockstep (one env step of each of the K agents) may take k / goal_sps. The rest of the loop takes
    k / rest_sps of it (measured without learning) and the greedy patrol checks ``greedy_s`` (per lockstep);
    what is left, times ``learn_every``, is the most one stacked sample + learning step may take. ``learn_s`` is
    what it takes now.
    """
    lockstep, rest = k / goal_sps, k / rest_sps
    left = lockstep - rest - greedy_s
    per_learn = left * learn_every
    return {
        "lockstep_s": lockstep,
        "rest_s": rest,
        "greedy_s": greedy_s,
        "left_s": left,
        "learn_allowed_s": per_learn,
        "speedup_needed": learn_s / per_learn if per_learn > 0 else float("inf"),
    }


def learning_step_flops(sizes: Sequence[int], batch: int) -> int:
    """Floating-point operations of the matrix products in one agent's learning step (2 per multiply-add).

    For layer widths ``sizes`` and a minibatch of ``batch``: Target_net's forward on s' (eq. 4), Eval_net's
    forward on s (eq. 5), dL/dW of every layer and dL/dh of every layer but the first (the input needs no
    gradient). Bias adds, ReLUs, the TD target and the optimizer are left out: this counts the least work.
    """
    macs = [fan_in * fan_out for fan_in, fan_out in pairwise(sizes)]
    forward = batch * sum(macs)
    return 2 * (3 * forward + batch * sum(macs[1:]))  # two forward passes and dL/dW cost one forward each


def matmul_peak(repeats: int = 7, n: int = 1024) -> float:
    """This core's float32 matrix-product rate (FLOP/s): torch on one thread, an n x n product, the fastest of
    ``repeats``. Large products run the BLAS kernel near its peak; the learning step's small ones cannot beat it.
    """
    import torch

    torch.set_num_threads(1)
    a, b = torch.rand(n, n), torch.rand(n, n)
    a @ b  # warm-up
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - started)
    return 2 * n**3 / best


def arithmetic_ceiling(budget: Budget) -> dict[str, Any]:
    """The batch's arithmetic alone, in this process: K agents' replay sample + learning step, and acting.

    An upper bound on ``train.num_seeds=K``: if the env, the Python of the loop, logging and the greedy patrols
    cost nothing, K agents would still spend one stacked learning step every ``learn_every`` env steps and one
    stacked Eval_net forward every step. The memories hold real transitions (random actions in the real envs);
    nothing else evicts the weights from the caches between calls, as the real loop's other work does.
    """
    import torch

    from dqn_patrol.batched import BatchedReplay
    from dqn_patrol.config import compose_config
    from dqn_patrol.learner import StackedLearner, flush_denormals
    from dqn_patrol.networks import QNetwork
    from dqn_patrol.train import make_env
    from dqn_patrol.vector_env import PatrolRingVectorEnv

    torch.set_num_threads(1)  # as the Trainer runs (the optimizer's in-place ops are torch's)
    cfg = compose_config([])
    k, a = budget.batched_k, cfg.agent
    envs_list = [make_env(cfg) for _ in range(k)]
    for e in envs_list:
        e.reset()
    envs = PatrolRingVectorEnv(envs_list)
    nets = [QNetwork(envs_list[0].obs_dim, envs_list[0].n_actions, a.hidden) for _ in range(k)]
    learner = StackedLearner(
        nets, optimizer=a.optimizer, lr=a.lr, gamma=a.gamma, replace_target_iter=a.replace_target_iter
    )
    fill = min(a.memory_size, budget.batched_steps)
    replay = BatchedReplay(k, a.memory_size, envs_list[0].obs_dim)
    rng, rows = np.random.default_rng(0), np.arange(k)
    obs = envs.observe()
    for _ in range(fill):  # real transitions, so the numbers (and their ranges) are the loop's
        actions = rng.integers(0, envs_list[0].n_actions, size=k)
        next_obs, rewards, terminated, truncated, _ = envs.step(actions)
        replay.add(rows, obs, actions, rewards, next_obs, terminated)
        obs = next_obs
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            obs[done] = envs.reset(done)
    rngs = [np.random.default_rng(i) for i in range(k)]
    calls = max(20, budget.batched_steps // a.learn_every // 20)
    rounds: list[dict[str, float]] = []  # per round: seconds per call of the sample, the learning step, acting
    with flush_denormals():
        for _ in range(5):
            r = {CEILING_SAMPLE: 0.0, CEILING_LEARN: 0.0, "act": 0.0}
            for _ in range(calls):
                t0 = time.perf_counter()
                batch = replay.sample(rows, rngs, a.batch_size)
                t1 = time.perf_counter()
                learner.learn(*batch)
                r[CEILING_SAMPLE] += t1 - t0
                r[CEILING_LEARN] += time.perf_counter() - t1
            started = time.perf_counter()
            for _ in range(calls):
                learner.greedy(obs)
            r["act"] = time.perf_counter() - started
            rounds.append({key: total / calls for key, total in r.items()})
    best = min(rounds, key=lambda r: r[CEILING_SAMPLE] + r[CEILING_LEARN])  # a bound should be generous
    t_learn, t_act = best[CEILING_SAMPLE] + best[CEILING_LEARN], min(r["act"] for r in rounds)
    per_step = t_learn / a.learn_every + t_act  # seconds of arithmetic per lockstep of K agents
    log(f"arithmetic ceiling K={k}: learning step {t_learn * 1e3:.2f} ms, acting {t_act * 1e6:.0f} µs")
    peak = matmul_peak()
    return {
        "k": k,
        "learn_every": a.learn_every,
        "batch_size": a.batch_size,
        "flops": k * learning_step_flops(nets[0].sizes, a.batch_size),  # the K agents' matrix products
        "matmul_peak": peak,
        "learn_s": t_learn,
        "act_s": t_act,
        "learn_only_sps": k * a.learn_every / t_learn,
        "sps": k / per_step,
        "parts_s": {name: best[name] for name in (CEILING_SAMPLE, CEILING_LEARN)},  # of the fastest round
    }


def batched_breakdown(budget: Budget, tmp: Path) -> dict[str, Any]:
    """Where a batched run's time goes: perf_counter wrappers round the calls of one in-process K-agent run.

    As :func:`direct_timing` for one agent: the K agents' replay sample and learning step, acting (the stacked
    Eval_net forward; the per-agent exploration draws are in "other"), the vector env, replay writes, the
    seeds' greedy patrol checks and logging. The loop time is the sum of the seeds' charged times.
    """
    from dqn_patrol.batched import BatchedTrainer
    from dqn_patrol.config import compose_config
    from dqn_patrol.vector_env import PatrolRingVectorEnv

    cfg = compose_config([*train_overrides(budget.batched_steps, f"train.num_seeds={budget.batched_k}")])
    batch = BatchedTrainer(cfg, Path(tempfile.mkdtemp(prefix="breakdown-", dir=tmp)))
    totals = dict.fromkeys(COMPONENTS, 0.0)
    targets: list[tuple[Any, str, str]] = [
        (batch.learner, "learn", LEARN),
        (batch.learner, "greedy", ACT),
        (batch.replay, "add", REPLAY_ADD),
        (batch.replay, "sample", REPLAY_SAMPLE),
    ]
    for trainer in batch.trainers:
        targets += [(trainer, "_log_learn", LOGGING), (trainer, "_greedy_check", GREEDY_CHECKS)]
    for obj, attr, name in targets:
        setattr(obj, attr, _timed(getattr(obj, attr), totals, name))
    # The vector env is built inside the loop: time its class's methods for the length of the run.
    originals = {attr: getattr(PatrolRingVectorEnv, attr) for attr in ("step", "reset")}
    try:
        for attr, fn in originals.items():
            setattr(PatrolRingVectorEnv, attr, _timed(fn, totals, ENV))
        batch.run()
    finally:
        for attr, fn in originals.items():
            setattr(PatrolRingVectorEnv, attr, fn)
    loop_s = sum(batch.charged)
    totals[OTHER] = loop_s - sum(v for key, v in totals.items() if key != OTHER)
    steps = budget.batched_steps
    log(f"batched breakdown K={budget.batched_k}: loop {loop_s:.1f} s, {loop_s / steps * 1e6:.0f} µs per lockstep")
    return {"k": budget.batched_k, "steps": steps, "loop_s": loop_s, "parts": totals}


# -------------------------------------------------------------------------------------------- profile

FuncKey = tuple[str, int, str]


def _is(func: FuncKey, file_suffix: str, name: str | None = None) -> bool:
    return func[0].replace(os.sep, "/").endswith(file_suffix) and (name is None or func[2] == name)


def _find(stats: dict[FuncKey, Any], file_suffix: str, name: str) -> FuncKey | None:
    return next((f for f in stats if _is(f, file_suffix, name)), None)


def _callees(stats: dict[FuncKey, Any], parent: FuncKey) -> dict[FuncKey, float]:
    """Cumulative seconds spent in each function called directly from ``parent`` (from those calls only)."""
    out: dict[FuncKey, float] = {}
    for func, (_cc, _nc, _tt, _ct, callers) in stats.items():
        entry = callers.get(parent)
        if entry is not None:
            out[func] = out.get(func, 0.0) + float(entry[3])
    return out


ENV = "env step/observe/reset"
ACT = "acting (epsilon-greedy + Eval_net forward)"
LEARN = "learning step"
REPLAY_ADD = "replay add"
REPLAY_SAMPLE = "replay sample"
LOGGING = "logging (TensorBoard scalars)"
GREEDY_CHECKS = "greedy patrol checks"
CHECKPOINTS = "checkpoints"
OTHER = "other (loop body, episode bookkeeping, mu schedule)"
COMPONENTS = (LEARN, ENV, ACT, REPLAY_ADD, REPLAY_SAMPLE, LOGGING, GREEDY_CHECKS, CHECKPOINTS, OTHER)

CEILING_SAMPLE = "replay sample"
CEILING_LEARN = "learning step (eqs. 4-6)"
# The batched loop's components (batched_breakdown): the exploration draws are inline, so they are in "other".
BATCHED_NAMES = {
    ACT: "acting (stacked Eval_net forward)",
    OTHER: "other (exploration draws, loop body, episode bookkeeping, mu schedule)",
}
TARGET_FORWARD = "Target_net forward on s' (eq. 4)"
TD = "TD target y (eq. 4)"
EVAL_FORWARD = "Eval_net forward on s (eq. 5)"
GRADIENT = "loss and hand-written gradient (eq. 5)"
OPT_STEP = "optimizer step (RMSprop, eq. 6)"
SYNC = "Target_net copy"
GLUE = "learn()'s own Python (K = 1 views, errstate)"
LEARN_PARTS = (TARGET_FORWARD, TD, EVAL_FORWARD, GRADIENT, OPT_STEP, SYNC, GLUE)


# (file, function or None for any, component) for the functions the training loop calls directly.
LOOP_CALLS: tuple[tuple[str, str | None, str], ...] = (
    ("dqn_patrol/env.py", None, ENV),
    ("dqn_patrol/agent.py", "act", ACT),
    ("dqn_patrol/agent.py", "learn", LEARN),
    ("dqn_patrol/replay.py", "add", REPLAY_ADD),
    ("dqn_patrol/replay.py", "sample", REPLAY_SAMPLE),
    ("dqn_patrol/train.py", "_log_learn", LOGGING),
    ("dqn_patrol/train.py", "_greedy_check", GREEDY_CHECKS),
    ("dqn_patrol/train.py", "save", CHECKPOINTS),
)


def _loop_component(func: FuncKey) -> str:
    return next((part for path, name, part in LOOP_CALLS if _is(func, path, name)), OTHER)


def learn_breakdown(stats: dict[FuncKey, Any], agent_learn: FuncKey) -> dict[str, float]:
    """Seconds of ``DQNAgent.learn`` in each part of the update (StackedLearner.learn and what it calls)."""
    parts = dict.fromkeys(LEARN_PARTS, 0.0)
    learner = _find(stats, "dqn_patrol/learner.py", "learn")
    if learner is None:
        parts[GLUE] = float(stats[agent_learn][3])
        return parts
    for func, sec in _callees(stats, learner).items():
        if _is(func, "dqn_patrol/backprop.py", "q_values"):
            parts[TARGET_FORWARD] += sec
        elif _is(func, "dqn_patrol/backprop.py", "td_target"):
            parts[TD] += sec
        elif _is(func, "dqn_patrol/backprop.py", "td_loss_and_grads"):
            forward = sum(t for f, t in _callees(stats, func).items() if _is(f, "dqn_patrol/backprop.py", "forward"))
            parts[EVAL_FORWARD] += forward
            parts[GRADIENT] += sec - forward
        elif _is(func, "dqn_patrol/optim.py", "step"):
            parts[OPT_STEP] += sec
        elif _is(func, "dqn_patrol/learner.py", "sync_target"):
            parts[SYNC] += sec
        else:
            parts[GLUE] += sec
    parts[GLUE] += float(stats[learner][2]) + float(stats[agent_learn][3]) - float(stats[learner][3])
    return parts


def _timed(fn: Callable[..., Any], totals: dict[str, float], name: str) -> Callable[..., Any]:
    clock = time.perf_counter

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += clock() - t0

    return wrapper


def direct_timing(cfg: Any, run_dir: Path) -> dict[str, Any]:
    """The loop's components timed with perf_counter wrappers on one Trainer's objects (no profiler).

    Each wrapper costs well under a microsecond, against hundreds per env step, so these shares are close
    to the unprofiled run's. What is not wrapped (or no longer exists under these names) counts as "other".
    """
    from dqn_patrol.train import Trainer

    trainer = Trainer(cfg, run_dir)
    totals = dict.fromkeys(COMPONENTS, 0.0)
    targets = [
        (trainer.env, "step", ENV),
        (trainer.env, "reset", ENV),
        (trainer.agent, "act", ACT),
        (trainer.agent, "learn", LEARN),
        (trainer.memory, "add", REPLAY_ADD),
        (trainer.memory, "sample", REPLAY_SAMPLE),
        (trainer, "_log_learn", LOGGING),
        (trainer, "_greedy_check", GREEDY_CHECKS),
    ]  # not Trainer.save: without train.checkpoint_every it runs only after the loop
    for obj, attr, name in targets:
        if callable(getattr(obj, attr, None)):
            setattr(obj, attr, _timed(getattr(obj, attr), totals, name))  # an instance attribute shadows the method
    metrics = trainer.run()
    loop_s = float(trainer.progress.elapsed_s)
    totals[OTHER] = loop_s - sum(v for k, v in totals.items() if k != OTHER)
    return {"steps": int(metrics["env_steps"]), "loop_s": loop_s, "parts": totals}


def profile(budget: Budget, tmp: Path) -> dict[str, Any]:
    """One training run timed directly, then one under cProfile, both in-process (``train(cfg, run_dir)``)."""
    from dqn_patrol.config import compose_config
    from dqn_patrol.train import train

    # A short run first loads what the Trainer imports lazily (TensorBoard, torch internals), so neither
    # measured run pays for imports.
    warm = compose_config(train_overrides(compose_config([]).agent.learn_start + 50))
    train(warm, Path(tempfile.mkdtemp(prefix="warmup-", dir=tmp)))
    cfg = compose_config(train_overrides(budget.profile_steps))
    direct = direct_timing(cfg, Path(tempfile.mkdtemp(prefix="direct-", dir=tmp)))
    log(f"direct timing: loop {direct['loop_s']:.2f} s")

    run_dir = Path(tempfile.mkdtemp(prefix="profile-", dir=tmp))
    prof = cProfile.Profile()
    started = time.perf_counter()
    prof.enable()
    metrics = train(cfg, run_dir)
    prof.disable()
    total = time.perf_counter() - started
    stats: dict[FuncKey, Any] = pstats.Stats(prof).stats  # type: ignore[attr-defined]

    loop = _find(stats, "dqn_patrol/train.py", "_loop")
    learn = _find(stats, "dqn_patrol/agent.py", "learn")
    greedy = _find(stats, "dqn_patrol/agent.py", "greedy")
    assert loop is not None and learn is not None, "the profile holds no training loop"
    loop_s = float(stats[loop][3])
    parts = dict.fromkeys(COMPONENTS, 0.0)
    for func, sec in _callees(stats, loop).items():
        parts[_loop_component(func)] += sec
    parts[OTHER] += float(stats[loop][2])  # the loop's own Python

    learn_s = float(stats[learn][3])
    learn_parts = learn_breakdown(stats, learn)

    # Acting: the share of greedy() (all its callers) spent in the network's forward, applied to act().
    forward_share = None
    acting = _find(stats, "dqn_patrol/learner.py", "greedy_actions")
    if greedy is not None and acting is not None and stats[greedy][3] > 0:
        fwd = sum(t for f, t in _callees(stats, acting).items() if _is(f, "dqn_patrol/backprop.py", "q_values"))
        forward_share = fwd / float(stats[greedy][3])

    top = sorted(stats.items(), key=lambda kv: kv[1][2], reverse=True)[:15]
    func_name: Callable[[FuncKey], str] = pstats.func_std_string  # type: ignore[attr-defined]
    top_rows = [(_short(func_name(f)), int(v[1]), float(v[2]), float(v[3])) for f, v in top]
    log(f"profile: loop {loop_s:.1f} s of {total:.1f} s (profiled)")
    return {
        "steps": int(metrics["env_steps"]),
        "learn_steps": int(metrics["total_training_steps"]),
        "log_every": int(cfg.train.log_every),
        "total_s": total,
        "loop_s": loop_s,
        "parts": parts,
        "learn_s": learn_s,
        "learn_parts": learn_parts,
        "act_forward_share": forward_share,
        "top": top_rows,
        "direct": direct,
    }


def _short(name: str) -> str:
    """A function's location relative to the repository or site-packages."""
    for prefix in (str(ROOT) + os.sep, *(p + os.sep for p in sys.path if p.endswith("site-packages"))):
        name = name.replace(prefix, "")
    return name


# ------------------------------------------------------------------------------------------- logging

LOG_TAGS = ("loss", "episode_reward", "episode_length", "epsilon_random", "mu", "segment", "episode")


def log_point_cost(points: int, tmp: Path) -> dict[str, float]:
    """CPU and wall seconds of one TensorBoard point as ``Trainer._log_learn`` writes it (7 scalars).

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
        return float(train(cfg, Path(tempfile.mkdtemp(prefix="logab-", dir=tmp)))["operation_time_s"])

    loop_s(0, f"train.max_env_steps={min(budget.steps, 2000)}", "train.log_every=1")  # warm-up, writes points
    on: list[float] = []
    off: list[float] = []
    for i in range(2 * budget.repeats):  # twice the repeats of section 1: pairs are cheap, the effect small
        arms = [(on, ()), (off, (f"train.log_every={LOG_OFF}",))]
        for times, extra in arms if i % 2 == 0 else arms[::-1]:
            times.append(loop_s(i, *extra))
    diffs = [(a - b) / b * 100 for a, b in zip(on, off, strict=True)]
    log(f"logging A/B in-process: median paired difference {median(diffs):+.1f}%")
    return {"on_s": on, "off_s": off, "diffs_pct": diffs}


# -------------------------------------------------------------------------------------------- replay


def replay_footprint() -> dict[str, Any]:
    from dqn_patrol.config import compose_config
    from dqn_patrol.replay import ReplayMemory
    from dqn_patrol.train import make_env

    cfg = compose_config([])
    obs_dim = int(make_env(cfg).observation_space.shape[0])  # type: ignore[index]
    per = ReplayMemory.bytes_per_transition(obs_dim)
    allocated = ReplayMemory(cfg.agent.memory_size, obs_dim, np.random.default_rng(0)).nbytes
    return {"obs_dim": obs_dim, "capacity": cfg.agent.memory_size, "per_transition": per, "allocated": allocated}


# -------------------------------------------------------------------------------------------- machine


def machine() -> dict[str, Any]:
    import torch

    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    facts: dict[str, Any] = {
        "cpu": model,
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    for pkg in ("gymnasium", "stable_baselines3"):
        try:
            facts[pkg] = __import__(pkg).__version__
        except ImportError:
            facts[pkg] = "not installed"
    return facts


def loadavg() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


# -------------------------------------------------------------------------------------------- report


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def report(res: dict[str, Any]) -> str:
    b: Budget = res["budget"]
    m = res["machine"]
    tp = res["throughput"]
    ours = summary(tp["runs"]["ours"])
    off = summary(tp["runs"]["ours_log_off"])
    lines = [
        "# dqn_patrol benchmark (`make bench`)",
        "",
        f"Written by `python -m experiments.bench.run{' --quick' if res['quick'] else ''}` in {res['elapsed_s']:.0f} s"
        f" on {m['date']}."
        + (" **Quick smoke mode: tiny budgets, one repeat; the numbers mean nothing.**" if res["quick"] else ""),
        "",
        SECTIONS[0],
        "",
        f"- CPU: {m['cpu']}; {m['logical_cpus']} logical CPUs ({m['usable_cpus']} usable by this process)",
        f"- Python {m['python']}, torch {m['torch']}, numpy {m['numpy']}, gymnasium {m['gymnasium']}, "
        f"stable-baselines3 {m['stable_baselines3']}; {m['platform']}",
        f"- Load average (1/5/15 min) at the start: {res['load_start']}, at the end: {res['load_end']}. Other "
        "processes may share the CPU (this is a shared machine), so absolute figures can vary by tens of per cent "
        "between runs; the runs alternate so that ratios are less affected.",
        "- Every run: torch.set_num_threads(1), device cpu, one process per run, default config (ring30, variant "
        "changeable, Table 1 hyperparameters) unless stated.",
        "",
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
    lines += table(header, rows)
    lines.append("")
    if tp["have_sb3"]:
        s0 = tp["runs"]["sb3"][0]
        lines += [
            "Per repeat (loop steps/s): ours "
            + ", ".join(fmt(r["loop_sps"]) for r in tp["runs"]["ours"])
            + "; SB3 "
            + ", ".join(fmt(r["loop_sps"]) for r in tp["runs"]["sb3"])
            + ".",
            "",
            "SB3 settings (experiments/bench/sb3_worker.py): `DQN('MlpPolicy', gym.make('dqn_patrol/PatrolRing-v0'), "
            "learning_rate=0.01, gamma=0.9, batch_size=32, buffer_size=20000, learning_starts=200, "
            "train_freq=(5, 'step'), gradient_steps=1, target_update_interval=1000, exploration_initial_eps=0.1, "
            "exploration_final_eps=0.1, max_grad_norm=1e10, policy_kwargs={net_arch: [64, 64], activation_fn: ReLU, "
            "optimizer_class: RMSprop, optimizer_kwargs: {alpha: 0.9}}, device='cpu', verbose=0)` and an empty "
            f"Logger. It did {s0['n_updates']:,} gradient steps per run (ours: one every 5 env steps after 200, the "
            "same count). Differences that do not change the cost per step: SB3's loss is smooth L1 (Huber), ours "
            "the MSE of eq. (5); SB3 still runs clip_grad_norm_ (never binding at 1e10); target_update_interval "
            "is in env steps in SB3 (1000 = 200 learning steps x 5); SB3's env is gym.make's default (mu = 0, no "
            "mu schedule) wrapped in Monitor and DummyVecEnv, ours steps the env directly with the changeable-mu "
            "schedule; reward values do not change the env's cost.",
        ]
    else:
        lines.append(
            "Stable-Baselines3: not available (stable-baselines3 is not installed: `pip install -e '.[bench]'`)."
        )
    lines.append("")

    env = res["env"]
    lines += [
        SECTIONS[2],
        "",
        f"{b.env_steps:,} steps with uniformly random actions (drawn up front), reset at every episode end, "
        f"median of {b.env_repeats}:",
        "",
    ]
    lines += table(
        ["env", "steps/s", "µs/step"],
        [
            ["PatrolRingEnv as the Trainer steps it", fmt(env["raw_sps"]), fmt(1e6 / env["raw_sps"], 1)],
            ["`gym.make('dqn_patrol/PatrolRing-v0')` (as SB3 gets it)", fmt(env["gym_make_sps"]), ""],
        ],
    )
    lines += [
        "",
        f"The whole training loop runs at {ours['loop_sps'] / env['raw_sps']:.0%} of the env's ceiling: the env "
        f"takes about {1e6 / env['raw_sps']:.0f} µs of the {1e6 / ours['loop_sps']:.0f} µs an env step of training "
        "costs (unprofiled figures).",
        "",
        SECTIONS[3],
        "",
    ]
    bt = tp["runs"]["batched"]
    k = res["budget"].batched_k
    sb3_sps = summary(tp["runs"]["sb3"])["loop_sps"] if tp["have_sb3"] else None
    agg = median([r["loop_sps"] for r in bt])
    lines += [
        f"`python -m dqn_patrol.train train.num_seeds={k} train.max_env_steps={res['budget'].batched_steps} "
        f"train.stop_on_loop=false`, in the rotation of section 1 ({len(bt)} repeats), medians: aggregate "
        f"**{fmt(agg)} env steps/s** (all {k} agents; loop time = the sum of the seeds' operation_time_s, their "
        f"shares of the batch's wall time), {fmt(median([r['wall_sps'] for r in bt]))} over the whole process; "
        f"{agg / ours['loop_sps']:.1f}x one agent's {fmt(ours['loop_sps'])}.",
        "",
        "Per repeat (aggregate loop steps/s): " + ", ".join(fmt(r["loop_sps"]) for r in bt) + ".",
    ]
    if sb3_sps is not None:
        lines += [
            "",
            f"Against SB3 (one agent, section 1): **{agg / sb3_sps:.1f}x** in aggregate "
            f"(goal: {BATCHED_GOAL:.0f}x at K = 32); "
            f"one agent alone: **{ours['loop_sps'] / sb3_sps:.2f}x** (goal: 5x).",
        ]
    ce = res["ceiling"]
    lines += [
        "",
        f"**Ceiling of the arithmetic** (K = {ce['k']}, in one process, nothing else running, the fastest of 5 "
        f"rounds): one stacked replay sample + learning step takes {ce['learn_s'] * 1e3:.2f} ms, one stacked "
        f"acting forward {ce['act_s'] * 1e6:.0f} µs. With a learning step every {ce['learn_every']} env steps, "
        f"K agents could not go faster than **{fmt(ce['sps'])} aggregate env steps/s** even if the env, the "
        f"loop's Python, logging and the greedy patrols cost nothing ({fmt(ce['learn_only_sps'])} from the "
        "learning step alone).",
    ]
    if sb3_sps is not None:
        lines.append(
            f"That is **{ce['sps'] / sb3_sps:.1f}x** SB3 ({ce['learn_only_sps'] / sb3_sps:.1f}x from the learning "
            "step alone): the bound on the batched ratio on this machine, with one core doing the arithmetic."
        )
    parts = ce["parts_s"]
    lines += [
        f"Of that step (the sample gathers {ce['k']} x {ce['batch_size']} random rows): "
        + ", ".join(f"{name} {t * 1e3:.2f} ms" for name, t in parts.items())
        + ".",
        "",
    ]
    bd = res["batched_breakdown"]
    per_step = bd["loop_s"] / bd["steps"]
    lines += [
        f"Where a batched run's time goes: one in-process run of K = {bd['k']} agents for {bd['steps']:,} env "
        f"steps with perf_counter wrappers round its calls (as section 4 does for one agent): loop "
        f"{bd['loop_s']:.1f} s, **{per_step * 1e6:.0f} µs per lockstep** of the {bd['k']} agents "
        f"({fmt(bd['k'] / per_step)} aggregate env steps/s).",
        "",
        *table(
            ["component", "share of loop", "µs per lockstep"],
            [
                [BATCHED_NAMES.get(name, name), f"{t / bd['loop_s']:.1%}", f"{t / bd['steps'] * 1e6:.1f}"]
                for name, t in sorted(bd["parts"].items(), key=lambda kv: -kv[1])
                if name != CHECKPOINTS
            ],
        ),
        "",
    ]
    lines += _goal_lines(res, sb3_sps)
    lines.append("")

    pr = res["profile"]
    direct = pr["direct"]
    loop_s, d_loop = pr["loop_s"], direct["loop_s"]
    lines += [
        SECTIONS[4],
        "",
        f"Two in-process runs of `train(compose_config([...]), run_dir)` ({pr['steps']:,} env steps, "
        f"{pr['learn_steps']:,} learning steps each) after a short warm-up run (lazy imports): one with "
        "perf_counter wrappers around the loop's calls (env.step/reset, agent.act, agent.learn, memory.add/sample, "
        f"logging, greedy checks; negligible overhead): loop {d_loop:.2f} s; one under cProfile: loop "
        f"{loop_s:.2f} s (the whole call {pr['total_s']:.2f} s, adding the SummaryWriter, the final greedy patrol "
        f"and the checkpoint). cProfile's per-call overhead ({loop_s / d_loop:.1f}x here) inflates Python-heavy "
        "parts (the env, the loop) more than the torch kernels, so the direct column is the one to trust for "
        "the top-level split, cProfile for the inside of the learning step.",
        "",
    ]
    order = sorted(COMPONENTS, key=lambda k: direct["parts"].get(k, 0.0), reverse=True)
    rows = [
        [
            name,
            f"{direct['parts'].get(name, 0.0) / d_loop:.1%}",
            fmt(direct["parts"].get(name, 0.0) * 1e6 / direct["steps"], 1),
            f"{pr['parts'].get(name, 0.0) / loop_s:.1%}",
        ]
        for name in order
        if direct["parts"].get(name, 0.0) or pr["parts"].get(name, 0.0)
    ]
    lines += table(["component", "share of loop (direct)", "µs per env step (direct)", "share (cProfile)"], rows)
    n_learn = max(pr["learn_steps"], 1)
    learn_direct = direct["parts"].get(LEARN, 0.0)
    lines += [
        "",
        f"Inside the learning step (cProfile; {pr['learn_s'] * 1e6 / n_learn:.0f} µs per learning step profiled, "
        f"{learn_direct * 1e6 / n_learn:.0f} µs unprofiled; one learning step per {pr['steps'] / n_learn:.1f} "
        "env steps):",
        "",
    ]
    lparts = sorted(pr["learn_parts"].items(), key=lambda kv: kv[1], reverse=True)
    rows = [[name, f"{sec / pr['learn_s']:.1%}", fmt(sec * 1e6 / n_learn, 1)] for name, sec in lparts if sec > 0]
    lines += table(["part", "share of learning step", "µs per learning step (profiled)"], rows)
    if pr["act_forward_share"] is not None:
        lines += [
            "",
            f"Acting: {pr['act_forward_share']:.0%} of `greedy()` (cProfile) is the Eval_net forward (the rest: "
            "argmax, the K = 1 reshapes, errstate).",
        ]
    lines += ["", "Top functions by own time (cProfile, whole call):", ""]
    rows = [[f"`{name}`", f"{calls:,}", f"{tt:.3f}", f"{ct:.3f}"] for name, calls, tt, ct in pr["top"]]
    lines += table(["function", "calls", "own s", "cumulative s"], rows)
    lines.append("")

    def pct(x: float, base: float) -> float:
        return (x - base) / base * 100 if base > 0 else float("nan")

    diffs = [pct(a["loop_s"], c["loop_s"]) for a, c in zip(tp["runs"]["ours"], tp["runs"]["ours_log_off"], strict=True)]
    lp = res["log_point"]
    n_points = pr["learn_steps"] // pr["log_every"]  # log points of a run at the default log_every
    micro_overhead = n_points * lp["cpu_s_per_point"] / d_loop * 100
    wall_overhead = pct(ours["loop_s"], off["loop_s"])
    best_overhead = pct(ours["best_loop_s"], off["best_loop_s"])
    direct_overhead = direct["parts"][LOGGING] / max(d_loop - direct["parts"][LOGGING], 1e-9) * 100
    ab = res["log_ab"]
    ab_overhead = median(ab["diffs_pct"])
    verdict = "within" if max(direct_overhead, micro_overhead, ab_overhead) <= LOGGING_TARGET_PCT else "**over**"
    lines += [
        SECTIONS[5],
        "",
        f"The same budget ({b.steps:,} env steps, {b.repeats} repeats, alternating with the runs above), "
        f"the default `train.log_every={pr['log_every']}` (a point of 7 scalars every {pr['log_every']} learning "
        "steps) against "
        f"`train.log_every={LOG_OFF}` (no scalar written; the SummaryWriter is still opened and closed); medians:",
        "",
    ]
    lines += table(
        ["logging", "loop s", "best loop s", "loop steps/s", "process s"],
        [
            [
                f"default (log_every={pr['log_every']})",
                fmt(ours["loop_s"], 3),
                fmt(ours["best_loop_s"], 3),
                fmt(ours["loop_sps"]),
                fmt(ours["wall_s"], 2),
            ],
            ["off", fmt(off["loop_s"], 3), fmt(off["best_loop_s"], 3), fmt(off["loop_sps"]), fmt(off["wall_s"], 2)],
        ],
    )
    lines += [
        "",
        "Overhead of TensorBoard logging, six ways:",
        "",
        f"- loop wall time, default vs off, medians: **{wall_overhead:+.1f}%** (per repeat: "
        + ", ".join(f"{d:+.1f}%" for d in diffs)
        + f"; median of these paired differences {median(diffs):+.1f}%);",
        f"- the same, best repeat of each: **{best_overhead:+.1f}%**;",
        f"- process CPU time (user + sys, all threads, set-up included), default vs off, medians: "
        f"**{pct(ours['cpu_s'], off['cpu_s']):+.1f}%**;",
        f"- direct timing of `Trainer._log_learn` in the run of section 4: **{direct_overhead:.1f}%** of the rest "
        f"of the loop ({direct['parts'][LOGGING] * 1e3:.0f} ms in {d_loop:.2f} s);",
        f"- a micro-benchmark of one log point (7 `add_scalar` calls, {lp['points']:,} points, process CPU time "
        f"with the writer's background thread and the final flush): {lp['cpu_s_per_point'] * 1e6:.0f} µs CPU "
        f"({lp['wall_s_per_point'] * 1e6:.0f} µs wall) per point; a run of {pr['learn_steps']:,} learning steps "
        f"writes {n_points} points: **{micro_overhead:.1f}%** of the loop above;",
        f"- in one process, on and off alternating with the same seed in each pair ({len(ab['diffs_pct'])} "
        f"pairs, after a warm-up): median of the paired differences **{ab_overhead:+.1f}%** (per pair: "
        + ", ".join(f"{d:+.1f}%" for d in ab["diffs_pct"])
        + f"; best of each arm {pct(min(ab['on_s']), min(ab['off_s'])):+.1f}%).",
        "",
        "The comparisons between processes include everything logging costs, but on a shared CPU their "
        "run-to-run noise (see the per-repeat figures) is larger than the effect; the direct timing (main "
        "thread), the micro-benchmark (all threads) and the in-process pairs measure the cost itself. Verdict "
        f"from those three: {verdict} the {LOGGING_TARGET_PCT:.0f}% target.",
        "",
    ]

    rp = res["replay"]
    lines += [
        SECTIONS[6],
        "",
        f"`ReplayMemory.bytes_per_transition({rp['obs_dim']})` = **{rp['per_transition']} bytes** (one float32 row: "
        f"obs and next obs {rp['obs_dim']} each, action, reward, terminal flag); the default memory_size "
        f"{rp['capacity']:,} preallocates **{rp['allocated']:,} bytes ({rp['allocated'] / 2**20:.1f} MiB)** "
        f"(`ReplayMemory.nbytes`; expected {rp['per_transition'] * rp['capacity']:,}), all at the start of a run.",
    ]
    if tp["have_sb3"]:
        s0 = tp["runs"]["sb3"][0]
        lines.append(
            f"For comparison SB3's ReplayBuffer for the same capacity holds {s0['replay_bytes']:,} bytes "
            f"({s0['replay_bytes'] / s0['replay_capacity']:.0f} bytes per transition)."
        )
    lines.append("")
    return "\n".join(lines)


def _goal_lines(res: dict[str, Any], sb3_sps: float | None) -> list[str]:
    """Section 3's last part: what the batched goal would leave the learning step, against the hardware's floor."""
    ce, bd, runs = res["ceiling"], res["batched_breakdown"], res["throughput"]["runs"]
    rest = median([r["loop_sps"] for r in runs["batched_no_learning"]])
    k, us = ce["k"], 1e6
    floor_s = ce["flops"] / ce["matmul_peak"]
    head = [
        f"**What {BATCHED_GOAL:.0f}x at K = {k} would take.** The same batched command with "
        f"`agent.learn_start={res['budget'].batched_steps}` (no replay sample, no learning step, and so no greedy "
        f"patrol), in the rotation of section 1: {fmt(rest)} aggregate env steps/s, median of "
        f"{len(runs['batched_no_learning'])} (per repeat: "
        + ", ".join(fmt(r["loop_sps"]) for r in runs["batched_no_learning"])
        + f"). The K agents' matrix products of one learning step (forward passes of eqs. 4 and 5, the gradient of "
        f"eq. 5) are {ce['flops'] / 1e6:.1f} MFLOP; this core multiplies float32 matrices at "
        f"{ce['matmul_peak'] / 1e9:.0f} GFLOP/s at best (torch, one thread, 1024 x 1024), so they need "
        f"{floor_s * us:.0f} µs however they are written.",
        "",
    ]
    if sb3_sps is None:
        return [*head, "(The budget needs SB3's figure: install the bench extra.)"]
    g = goal_budget(
        k=k,
        goal_sps=BATCHED_GOAL * sb3_sps,
        rest_sps=rest,
        greedy_s=bd["parts"][GREEDY_CHECKS] / bd["steps"],
        learn_every=ce["learn_every"],
        learn_s=ce["learn_s"],
    )
    rows = [
        [
            f"one lockstep at {BATCHED_GOAL:.0f}x SB3 ({fmt(BATCHED_GOAL * sb3_sps)} aggregate steps/s)",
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
    else:
        verdict = (
            f"the learning step would have to be {g['speedup_needed']:.1f}x faster than now, its matrix products "
            f"then filling {floor_s / g['learn_allowed_s']:.0%} of it at this core's peak"
        )
    return [*head, *table(["per lockstep of the K agents", "µs"], rows), "", f"Verdict: {verdict}."]


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return dataclasses.asdict(x)
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="dqn_patrol throughput benchmark against Stable-Baselines3 DQN")
    parser.add_argument("--quick", action="store_true", help="smoke mode: tiny budgets, one repeat")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"Markdown report (default {DEFAULT_OUT})")
    parser.add_argument("--steps", type=int, help="env steps per training run (and of the profile)")
    parser.add_argument("--repeats", type=int, help="alternating repeats")
    args = parser.parse_args(argv)
    budget = QUICK if args.quick else FULL
    if args.steps is not None:
        budget = dataclasses.replace(budget, steps=args.steps, profile_steps=args.steps)
    if args.repeats is not None:
        budget = dataclasses.replace(budget, repeats=args.repeats)

    started = time.perf_counter()
    res: dict[str, Any] = {"quick": args.quick, "budget": budget, "load_start": loadavg(), "machine": machine()}
    with tempfile.TemporaryDirectory(prefix="dqn_patrol-bench-") as tmp_name:
        tmp = Path(tmp_name)
        res["throughput"] = throughput(budget, tmp)
        res["ceiling"] = arithmetic_ceiling(budget)
        res["batched_breakdown"] = batched_breakdown(budget, tmp)
        res["env"] = env_ceiling(budget)
        res["profile"] = profile(budget, tmp)
        res["log_point"] = log_point_cost(200 if args.quick else 2000, tmp)
        res["log_ab"] = logging_ab(budget, tmp)
    res["replay"] = replay_footprint()
    res["load_end"] = loadavg()
    res["elapsed_s"] = time.perf_counter() - started

    text = report(res)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(_jsonable(res), indent=2) + "\n")
    log(f"wrote {args.out} and {args.out.with_suffix('.json')} in {res['elapsed_s']:.0f} s")


if __name__ == "__main__":
    main()
