"""``python -m experiments.setup_times`` (``make time-setup``): how long a newcomer's set-up takes, into
``experiments/setup/times.json``, the file the README's install and test times are read from.

Each round clones this repository's HEAD into a temporary dir, as a newcomer would, and times there:

- ``make install`` with empty package caches (uv's and pip's in a fresh temporary dir: every package is fetched,
  uv too where it is bootstrapped), then the venv's size (``du``);
- ``make install`` in a second fresh clone with the caches the first filled (a second checkout on the same
  machine);
- ``make test`` in the first clone (its venv installed), then the README's Python example there.

The rounds alternate the three. The file keeps each command's wall and CPU seconds and the load average before it
(the machine may be shared), the CPU (``/proc/cpuinfo``), its logical CPUs and the date; the README's sentence of
set-up times, the medians, is rewritten from it (tests/test_readme.py holds the two equal). ``--out`` writes
elsewhere and leaves the README as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from experiments.machine import cpu_model

ROOT = Path(__file__).resolve().parents[1]
TIMES = ROOT / "experiments" / "setup" / "times.json"
README = ROOT / "README.md"
SENTENCE = re.compile(r"On a fresh clone `make install` took .*?\(`make time-setup` measures\s+again\)\.", re.S)


def duration(seconds: float) -> str:
    """A time as the README writes it: ``48 s`` below two minutes, else ``2 min 5 s``."""
    s = round(seconds)
    return f"{s} s" if s < 120 else f"{s // 60} min {s % 60} s"


def readme_sentence(times: dict[str, Any]) -> str:
    """The README's sentence of set-up times, every figure from ``times`` (tests/test_readme.py holds them equal)."""
    m = times["median"]
    # a file measured before the example was timed has no example_s
    example = f"; the Python example below took {duration(m['example_s'])}" if "example_s" in m else ""
    return (
        f"On a fresh clone `make install` took {duration(m['install_s'])} with empty package caches "
        f"({duration(m['install_warm_s'])} with them filled) into a {m['venv_mb']:,} MB `.venv`, and `make test` "
        f"{duration(m['test_s'])}{example}: medians, on an {times['cpu']} ({times['logical_cpus']} "
        f"logical CPUs, shared), {times['date']}, from `experiments/setup/times.json` (`make time-setup` measures "
        "again)."
    )


def python_example() -> str:
    """The README's Python example (its first python block), as a newcomer runs it in a fresh clone."""
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)[0]


def timed(cmd: list[str], cwd: Path, env: dict[str, str], log: Path) -> dict[str, Any]:
    """Wall seconds, and the CPU seconds of every process it ran (what a loaded machine changes least)."""
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with log.open("w") as out:
        proc = subprocess.run(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{log.read_text()[-6000:]}\nsetup_times: {' '.join(cmd)} in {cwd} failed (exit {proc.returncode})")
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return {"s": round(wall, 1), "cpu_s": round(cpu, 1), "load_before": round(load, 2)}


def clone(dest: Path) -> Path:
    subprocess.run(["git", "clone", "-q", str(ROOT), str(dest)], check=True)
    return dest


def round_of(work: Path, env: dict[str, str], i: int) -> dict[str, Any]:
    caches = work / f"caches{i}"
    env = {**env, "UV_CACHE_DIR": str(caches / "uv"), "PIP_CACHE_DIR": str(caches / "pip")}
    first, second = clone(work / f"clone{i}a"), clone(work / f"clone{i}b")
    install = timed(["make", "install"], first, env, work / f"install{i}.log")
    venv_mb = int(subprocess.run(["du", "-sm", ".venv"], cwd=first, capture_output=True, text=True).stdout.split()[0])
    installer = "uv" if (first / ".uv" / "bin" / "uv").exists() or shutil.which("uv", path=env["PATH"]) else "pip"
    warm = timed(["make", "install"], second, env, work / f"install{i}b.log")
    shutil.rmtree(second)
    test = timed(["make", "test"], first, env, work / f"test{i}.log")
    summary = (work / f"test{i}.log").read_text().strip().splitlines()[-1]
    example = timed([str(first / ".venv" / "bin" / "python"), "-c", python_example()], first, env, work / f"ex{i}.log")
    shutil.rmtree(first)
    shutil.rmtree(caches)
    print(f"round {i}: install {install['s']} s ({installer}, {venv_mb} MB), again {warm['s']} s, test {test['s']} s")
    return {
        "install": install,
        "install_warm": warm,
        "test": test,
        "example": example,
        "venv_mb": venv_mb,
        "installer": installer,
        "test_summary": re.sub(r"=+", "", summary).strip(),
    }


def summary(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "commit": head.strip(),
        "python": sys.version.split()[0],
        "rounds": len(rounds),
        "median": {
            "install_s": statistics.median(r["install"]["s"] for r in rounds),
            "install_warm_s": statistics.median(r["install_warm"]["s"] for r in rounds),
            "test_s": statistics.median(r["test"]["s"] for r in rounds),
            "example_s": statistics.median(r["example"]["s"] for r in rounds),
            "venv_mb": int(statistics.median(r["venv_mb"] for r in rounds)),
        },
        "runs": rounds,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", type=Path, default=TIMES, help=f"default {TIMES.relative_to(ROOT)}, and the README with it")
    args = p.parse_args(argv)
    out = args.out.resolve()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MAKE", "MFLAGS", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(d for d in env.get("PATH", "").split(os.pathsep) if ".venv" not in d)
    rounds: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="dqn_patrol_setup_") as tmp:
        for i in range(args.rounds):  # written after each round: a long one stopped early keeps what it measured
            rounds.append(round_of(Path(tmp), env, i))
            times = summary(rounds)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(times, indent=2) + "\n")
            if out == TIMES:
                write_readme(times)
    print(f"{out}:\n{readme_sentence(times)}")
    return 0


def write_readme(times: dict[str, Any]) -> None:
    """The README with its sentence of set-up times replaced by this measurement's, wrapped at 120 characters."""
    text = README.read_text()
    if not SENTENCE.search(text):
        sys.exit(f"setup_times: {README} has no sentence of set-up times to replace")
    head, tail = SENTENCE.split(text, maxsplit=1)
    line = head[head.rfind("\n") + 1 :]  # what precedes the sentence on its first line
    head, lines = head[: len(head) - len(line)], []
    for word in readme_sentence(times).split():
        if len(line) + 1 + len(word) > 120 and line.strip():
            lines.append(line.rstrip())
            line = ""
        line = f"{line} {word}" if line.strip() else f"{line}{word}"
    README.write_text(head + "\n".join([*lines, line]) + tail)


if __name__ == "__main__":
    sys.exit(main())
