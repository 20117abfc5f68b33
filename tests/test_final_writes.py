"""A real SIGKILL right after each write of a run's end (the finished checkpoint, losses.npy, metrics.json): the
rerun of the same command ends in the run never killed, metrics, losses and every TensorBoard point."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from experiments.final_kill import FINAL_WRITES
from tests.conftest import ROOT
from tests.test_reliability import raw_points

OVERRIDES = ["variant=dqn", "train.max_env_steps=1200", "train.stop_on_loop=false", "train.progress=false"]


def run(args: list[str], killer: str | None = None) -> subprocess.CompletedProcess[str]:
    # the CLI, or the CLI with one of the end's writes patched to SIGKILL it just after it wrote its file
    head = (
        [sys.executable, "-m", "experiments.final_kill", killer]
        if killer
        else [sys.executable, "-m", "dqn_patrol.train"]
    )
    return subprocess.run([*head, *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.slow
@pytest.mark.parametrize("write", FINAL_WRITES)
def test_a_kill_after_any_final_write_reruns_to_the_run_never_killed(tmp_path, write):
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    assert run([*OVERRIDES, f"hydra.run.dir={ref}"]).returncode == 0
    proc = run([*OVERRIDES, f"hydra.run.dir={killed}"], killer=write)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    again = run([*OVERRIDES, f"hydra.run.dir={killed}"])
    assert again.returncode == 0, again.stderr[-2000:]
    times = ("operation_time_s", "first_greedy_loop_time_s")
    ours, theirs = (json.loads((d / "metrics.json").read_text()) for d in (killed, ref))
    assert {k: v for k, v in ours.items() if k not in times} == {k: v for k, v in theirs.items() if k not in times}
    np.testing.assert_array_equal(np.load(killed / "losses.npy"), np.load(ref / "losses.npy"))
    points = raw_points(killed)
    assert sorted(points) == sorted(raw_points(ref)) and len(points) >= 20
