"""The committed pretrained agent (make pretrained) evaluates on a fresh clone: its greedy patrol and GIF."""

from __future__ import annotations

import json
import subprocess

from dqn_patrol.run.checkpoint import load_checkpoint
from dqn_patrol.run.resume import CHECKPOINT_FORMAT
from tests.conftest import PYTHON, ROOT

AGENT = ROOT / "pretrained" / "changeable_ring30"


def test_the_pretrained_agent_is_this_versions_and_patrols_the_loop(tmp_path):
    state = load_checkpoint(AGENT / "checkpoint.pt")
    assert state["format"] == CHECKPOINT_FORMAT, "regenerate it: make pretrained"
    assert state["finished"] and state["config"]["variant"]["name"] == "changeable"
    out = tmp_path / "route.png"
    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.evaluate", str(AGENT), "--gif", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    metrics = json.loads((AGENT / "metrics.json").read_text())
    assert summary["greedy_loop_completed"] and summary["path_length"] == metrics["greedy_path_length"]
    assert out.stat().st_size > 0 and (tmp_path / "patrol.gif").stat().st_size > 1000
