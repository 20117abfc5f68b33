"""Aggregate env steps per second of ``train.num_seeds=K`` against one agent (``train.num_seeds=1``).

Both are the one training loop (dqn_patrol/run/loop.py). Every configuration trains on the same budget
(``train.max_env_steps`` per agent, ``stop_on_loop=false``) and is timed from the call to ``train`` to its
return (set-up and result files included).
After an untimed warm-up (the first optimizer of a process imports torch._dynamo), the configurations are
interleaved, repeat by repeat, so a change of load on the machine hits them alike; the median of the repeats
is reported, with the CPU-time rate beside it (process CPU seconds, which contention from other processes
inflates less than wall seconds) and the load average around each run. Other people's jobs on the machine
change these figures by tens of per cent: compare rows of one run of this script, not runs.

    .venv/bin/python experiments/bench_batched.py                 # K = 1, 8, 32, 3 repeats, 20000 steps
    .venv/bin/python experiments/bench_batched.py --profile 32    # cProfile one K=32 run instead
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dqn_patrol.config import compose_config  # noqa: E402
from dqn_patrol.train import train  # noqa: E402


def overrides(steps: int, k: int) -> list[str]:
    return [f"train.max_env_steps={steps}", "train.stop_on_loop=false", "train.progress=false", f"train.num_seeds={k}"]


def name(k: int) -> str:
    return "single (K=1)" if k == 1 else f"batched K={k}"


def run_once(k: int, steps: int, work: Path) -> dict[str, Any]:
    run_dir = Path(tempfile.mkdtemp(dir=work))
    load_before = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), time.process_time()
    train(compose_config(overrides(steps, k)), run_dir)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env_steps = k * steps
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "steps_per_s": env_steps / wall,
        "steps_per_cpu_s": env_steps / cpu,
        "load": (load_before + os.getloadavg()[0]) / 2,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="train.max_env_steps of every agent")
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", type=int, default=None, metavar="K", help="cProfile one run of K agents")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.profile is not None:
            cfg = compose_config(overrides(args.steps, args.profile))
            prof = cProfile.Profile()
            prof.runcall(train, cfg, work / "profile")
            stats = pstats.Stats(prof)
            stats.sort_stats("tottime").print_stats(30)
            stats.sort_stats("cumtime").print_stats(25)
            return
        # Warm-up, untimed: the first optimizer of a process imports torch._dynamo, paid by whoever is first.
        run_once(1, 300, work)
        run_once(2, 300, work)
        configs = [(name(k), k) for k in sorted({1, *args.ks})]  # K = 1 is the single run, the baseline
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in configs}
        for rep in range(args.repeats):
            for label, k in configs:
                r = run_once(k, args.steps, work)
                runs[label].append(r)
                print(
                    f"repeat {rep + 1} {label:22s} {r['steps_per_s']:9.0f} steps/s  "
                    f"({r['steps_per_cpu_s']:.0f}/CPU s, {r['wall_s']:.1f} s, load {r['load']:.1f})",
                    flush=True,
                )

    single = statistics.median(r["steps_per_s"] for r in runs[name(1)])
    print(f"\nmedian of {args.repeats}, {args.steps} env steps per agent, {os.cpu_count()} CPUs")
    print(f"{'':22s} {'steps/s':>9s} {'x single':>9s} {'steps/CPU s':>12s} {'load':>5s}")
    summary = {}
    for label, _ in configs:
        rate = statistics.median(r["steps_per_s"] for r in runs[label])
        cpu_rate = statistics.median(r["steps_per_cpu_s"] for r in runs[label])
        load = statistics.median(r["load"] for r in runs[label])
        summary[label] = {"steps_per_s": rate, "x_single": rate / single, "steps_per_cpu_s": cpu_rate, "load": load}
        print(f"{label:22s} {rate:9.0f} {rate / single:9.1f} {cpu_rate:12.0f} {load:5.1f}")
    if args.out:
        args.out.write_text(json.dumps({"steps": args.steps, "summary": summary, "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
