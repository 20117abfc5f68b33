"""The README's commands, pasted in order into a fresh shell on a fresh copy of the repository, all work."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from experiments.setup_times import TIMES, readme_sentence
from tests.conftest import ROOT

SERVERS = ("make tensorboard",)  # they run until stopped: each must start and keep running


def readme_blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def fresh_copy(dest: Path) -> Path:
    """The repository's files as a clone has them (tracked and not ignored), times kept, sharing the built .venv."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, files):
        src = ROOT / name.decode()
        if src.is_file():
            (dest / name.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name.decode())
    os.symlink(ROOT / ".venv", dest / ".venv")  # make install: already built (its stamp is newer than pyproject)
    return dest


def readme_text() -> str:
    return " ".join((ROOT / "README.md").read_text().split())  # line breaks as spaces


def test_the_readme_states_the_committed_setup_times_and_their_cpu():
    times = json.loads(TIMES.read_text())
    assert times["cpu"] in readme_sentence(times) and times["date"] in readme_sentence(times)
    assert readme_sentence(times) in readme_text()


def test_every_time_the_readme_states_is_from_a_results_file():
    rest = readme_text().replace(readme_sentence(json.loads(TIMES.read_text())), "")
    assert re.findall(r"\b\d[\d,.]*\s*(?:s|sec|seconds?|min|minutes?|h|hours?)\b", rest) == []


@pytest.mark.slow
def test_every_readme_command_works_pasted_in_order_into_a_fresh_shell(tmp_path):
    repo = fresh_copy(tmp_path / "clone")
    env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(tmp_path), "LANG": "C.UTF-8"}
    usage = readme_blocks("bash")[1]  # "Use it": the block a newcomer pastes
    script = []
    for line in usage.splitlines():
        command = line.split("  #")[0].strip()
        if not command:
            continue
        if command.startswith(SERVERS):  # up for 10 s without failing is working
            command = f"timeout 10 {command} || test $? -eq 124"
        script.append(command)
    proc = subprocess.run(
        ["bash", "--noprofile", "--norc", "-e", "-c", "\n".join(script)],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    run = repo / "outputs" / "changeable" / "seed0"
    assert (run / "metrics.json").is_file() and (run / "route.png").is_file() and (run / "patrol.gif").is_file()
    assert (repo / "outputs" / "mu05" / "train.max_env_steps=20000" / "seed0" / "metrics.json").is_file()
    assert (repo / "multirun" / "table2" / "seeds2" / "report" / "table2.md").is_file()
    compared = (repo / "outputs" / "compare" / "compare.md").read_text()  # the two runs, named by what differs
    assert "| defaults | 1 | 0 |" in compared and "| mu=0.5 train.max_env_steps=20000 | 1 | 0 |" in compared
    python = readme_blocks("python")[0]
    proc = subprocess.run(
        [str(repo / ".venv" / "bin" / "python"), "-c", python], cwd=repo, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (repo / "outputs" / "quick" / "metrics.json").is_file()
    assert proc.stdout.startswith("True outputs/quick")  # the example's budget completes the loop
    ignored = subprocess.run(["git", "check-ignore", "-q", "outputs/quick/metrics.json"], cwd=ROOT)
    assert ignored.returncode == 0  # written where .gitignore covers it
