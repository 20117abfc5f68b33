"""The machine the bench ran on (the report's first section)."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.bench.common import SECTIONS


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


def lines(res: dict[str, Any]) -> list[str]:
    m = res["machine"]
    return [
        SECTIONS[0],
        "",
        f"- CPU: {m['cpu']}; {m['logical_cpus']} logical CPUs ({m['usable_cpus']} usable by this process)",
        f"- Python {m['python']}, torch {m['torch']}, numpy {m['numpy']}, gymnasium {m['gymnasium']}, "
        f"stable-baselines3 {m['stable_baselines3']}; {m['platform']}",
        f"- Load average (1/5/15 min) at the start: {res['load_start']}, at the end: {res['load_end']}. Other "
        "processes may share the CPU (this is a shared machine), so absolute figures can vary by tens of per cent "
        "between runs; the runs alternate so that ratios are less affected.",
        "- Every run: torch.set_num_threads(1), device cpu, one process per run, default config (ring30, variant "
        "changeable, algo=dqn, Table 1 hyperparameters) unless stated.",
        "",
    ]
