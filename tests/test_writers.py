"""One writer per run, whatever the directory: the same dir, a dir below a batch's, a dir above a run's, a deleted
lock file; a refused command writes nothing (docs/reliability.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import PYTHON, ROOT
from tests.test_reliability import assert_one_line_error, assert_precheck_error, train_cli

LONG = ["train.max_env_steps=400000", "train.stop_on_loop=false", "train.progress=false"]
SHORT = ["train.max_env_steps=300", "train.stop_on_loop=false", "train.progress=false"]


def start_writer(run: Path, *extra: str, sweep: bool = False) -> subprocess.Popen[bytes]:
    """A real training run in ``run`` (``sweep``: a -m sweep of one job into the sweep dir ``run``), returned once
    it trains (its first event file exists)."""
    where = [f"hydra.sweep.dir={run}"] if sweep else [f"hydra.run.dir={run}"]
    proc = subprocess.Popen(
        [PYTHON, "-m", "dqn_patrol.train", *(["-m"] if sweep else []), *LONG, *extra, *where],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while not any(run.glob("**/events.out.tfevents.*")) and time.time() < deadline:
        assert proc.poll() is None, "the writer ended before it trained"
        time.sleep(0.05)
    return proc


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


def untouched(d: Path, existed: bool) -> bool:
    """A refused command made nothing in ``d``: no dir that was not there, no .hydra/ or train.log of its own."""
    return d.exists() == existed and not (d / ".hydra").exists() and not (d / "train.log").exists()


@pytest.mark.slow
def test_nested_writers_are_refused_in_one_line_and_write_nothing(tmp_path, capsys):
    """A batch writes R: a run in R/seed0, or deeper, is refused. A run writes S/inner: a batch on S is refused.
    Siblings are not refused (a run beside them)."""
    batch, single = tmp_path / "R", tmp_path / "S" / "inner"
    writers = [start_writer(batch, "train.num_seeds=2"), start_writer(single)]
    try:
        inside = [batch / "seed0", batch / "seed1" / "deeper", batch / "other"]
        for d in inside:
            existed = d.exists()
            assert_precheck_error(capsys, [*SHORT, f"hydra.run.dir={d}"], str(d), str(batch), "another process")
            assert untouched(d, existed)
        assert_precheck_error(capsys, [*SHORT, f"hydra.run.dir={single.parent}"], "another process")
        assert not (single.parent / ".hydra").exists()
        # and through the real CLI: Hydra never starts, so it writes no .hydra/ into the batch's seed dir
        proc = train_cli(*SHORT, f"hydra.run.dir={batch / 'seed0'}")
        assert_one_line_error(proc, "another process")
        assert not (batch / "seed0" / ".hydra").exists() and not (batch / "seed0" / "train.log").exists()
        beside = train_cli(*SHORT, f"hydra.run.dir={tmp_path / 'S' / 'beside'}")  # a sibling of a running run
        assert beside.returncode == 0, beside.stderr
        assert all(w.poll() is None for w in writers), f"a writer ended early (exit {[w.poll() for w in writers]})"
    finally:
        for w in writers:
            stop(w)


@pytest.mark.slow
def test_deleting_the_lock_file_admits_no_second_writer(tmp_path, capsys):
    run = tmp_path / "run"
    writer = start_writer(run)
    try:
        for hidden in run.glob(".lock*"):  # whatever lock file a version keeps: gone
            hidden.unlink()
        hydra_config = (run / ".hydra" / "config.yaml").read_text()
        assert_precheck_error(capsys, [*SHORT, f"hydra.run.dir={run}"], str(run), "another process")
        proc = train_cli(*SHORT, "agent.lr=0.02", f"hydra.run.dir={run}")
        assert_one_line_error(proc, "another process")
        assert (run / ".hydra" / "config.yaml").read_text() == hydra_config  # the refused one wrote nothing there
        assert writer.poll() is None, "the writer ended early: nothing was tested"
    finally:
        stop(writer)


@pytest.mark.slow  # make test: the lock's in-process tests (test_reliability)
@pytest.mark.parametrize("nested", ["below", "same", "above"])
def test_the_python_api_holds_the_same_lock(tmp_path, nested):
    """dqn_patrol.train takes the CLI's lock: a second writer through the API is refused, nothing made."""
    import dqn_patrol
    from dqn_patrol.run.checkpoint import RunDirBusy

    run = tmp_path / "R"
    writer = start_writer(run, "train.num_seeds=2") if nested != "above" else start_writer(run / "seed0")
    try:
        target = {"same": run, "below": run / "seed0" / "x", "above": run}[nested]
        log = run / "train.log"
        before = log.read_text() if log.exists() else None
        with pytest.raises(RunDirBusy, match="another process"):
            dqn_patrol.train(SHORT, run_dir=target)
        assert (log.read_text() if log.exists() else None) == before  # the refused call logged nothing there
        assert nested != "below" or not target.exists()
    finally:
        stop(writer)


@pytest.mark.slow
def test_a_second_sweep_into_a_running_sweeps_dir_is_refused_before_hydra_writes_there(tmp_path):
    """Hydra writes a job's .hydra/ before the job's own lock is taken; the first sweep holds its sweep dir (a
    shared lock), so a second one into it is refused at once and the running job's record stays its own."""
    sweep = tmp_path / "S"
    first = start_writer(sweep, "seed=0", sweep=True)
    try:
        (record,) = sweep.glob("**/.hydra/overrides.yaml")
        before = record.read_text()
        second = train_cli("-m", "seed=0,1", *SHORT, f"hydra.sweep.dir={sweep}")
        assert_one_line_error(second, f"hydra.sweep.dir={sweep} is being written by another process")
        assert record.read_text() == before and len(list(sweep.glob("**/.hydra"))) == 1
        beside = train_cli(*SHORT, f"hydra.run.dir={tmp_path / 'beside'}")  # outside it: not refused
        assert beside.returncode == 0, beside.stderr
        assert first.poll() is None, f"the first sweep ended early (exit {first.poll()})"
    finally:
        stop(first)
    again = train_cli("-m", "seed=5", *SHORT, f"hydra.sweep.dir={sweep}")  # once it is gone, the dir is free
    assert again.returncode == 0, again.stderr
