"""``make bench``: how fast dqn_patrol trains against Stable-Baselines3's DQN, and where the time goes.

``python -m experiments.bench.run [--quick] [--out FILE]`` prints a Markdown report and writes it to results.md
here (the raw numbers to results.json): 1. env steps/s of ours at K = 1 and 32 and of SB3's DQN, the speed guard
(``throughput.py``, ``sb3_worker.py``); 2. a K sweep (``throughput.py``); 3. a cProfile of the K = 1 loop
(``profiling.py``); 4. each preset's learning step (``presets.py``). Without ``stable_baselines3`` (the ``bench``
extra) SB3 is skipped and the report says so. ``--quick``: a smoke mode for the tests; its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from experiments.bench import common, presets, profiling, throughput
from experiments.bench.common import SECTIONS, Budget, log
from experiments.machine import cpu_model


def _version(module: str) -> str:
    try:
        return str(__import__(module).__version__)
    except ImportError:
        return "not installed"


def header(res: dict[str, Any]) -> list[str]:
    b: Budget = res["budget"]
    cpu = cpu_model()
    versions = ", ".join(f"{m} {_version(m)}" for m in ("torch", "numpy", "gymnasium", "stable_baselines3"))
    return [
        "# dqn_patrol benchmark (`make bench`)",
        "",
        f"Written by `python -m experiments.bench.run{' --quick' if res['quick'] else ''}` in "
        f"{res['elapsed_s']:.0f} s on {res['date']}."
        + (" **Quick smoke mode: tiny budgets, one repeat; the numbers mean nothing.**" if res["quick"] else ""),
        "",
        f"**Speed guard: {common.GUARD}.** {throughput.guard(res['throughput'], b.big_k)}",
        "",
        SECTIONS[0],
        "",
        f"- CPU: {cpu}; {len(os.sched_getaffinity(0))} usable of {os.cpu_count()} logical CPUs; load average "
        f"(1/5/15 min) at the end: {' / '.join(f'{x:.2f}' for x in os.getloadavg())}. Other processes may share "
        "the CPU: the runs alternate so that ratios suffer less.",
        f"- Python {platform.python_version()}, {versions}; {platform.platform()}. Every run: one torch thread, "
        "device cpu, the default config (ring30, variant changeable, algo=dqn) unless stated.",
        "",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="dqn_patrol's training speed against Stable-Baselines3 DQN")
    parser.add_argument("--quick", action="store_true", help="smoke mode: tiny budgets, one repeat")
    parser.add_argument("--out", type=Path, default=common.HERE / "results.md", help="the report (default results.md)")
    args = parser.parse_args(argv)
    b, started = common.QUICK if args.quick else common.FULL, time.perf_counter()
    res: dict[str, Any] = {"quick": args.quick, "budget": b, "date": time.strftime("%Y-%m-%d %H:%M %Z")}
    with tempfile.TemporaryDirectory(prefix="dqn_patrol-bench-") as name:
        res["throughput"] = throughput.throughput(b, tmp := Path(name))
        res["sweep"] = throughput.sweep(b, tmp)
        res["profile"] = profiling.profile(b, tmp)
        res["presets"] = presets.preset_costs(b, tmp)
    res["elapsed_s"] = time.perf_counter() - started
    out = [*header(res), *throughput.lines(res), *throughput.sweep_lines(res), *profiling.lines(res)]
    print(text := "\n".join([*out, *presets.lines(res)]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps({**res, "budget": dataclasses.asdict(b)}, indent=2) + "\n")
    log(f"wrote {args.out} and {args.out.with_suffix('.json')} in {res['elapsed_s']:.0f} s")


if __name__ == "__main__":
    main()
