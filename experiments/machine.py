"""The machine a result was measured on, as the reports name it."""

from __future__ import annotations

from pathlib import Path


def cpu_model(fallback: str = "unknown") -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else ``fallback``."""
    try:
        info = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return fallback
    return next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), fallback)
