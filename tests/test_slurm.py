"""Sweeps on a real Slurm cluster (``hydra/launcher=slurm``): the same results as a local run, and a job cancelled
or timed out mid-run is reported with its Slurm state and resumed by rerunning the sweep.

Needs a running cluster: ``make slurm-up`` (cluster/slurm/up.sh) starts one on this machine, ``make test-slurm``
runs these. SLURM_CONF names the cluster; unset, the one of cluster/slurm/up.sh is used where it is up.
Skipped, with the reason, where ``sinfo`` is missing or no cluster answers.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PYTHON, ROOT

pytestmark = pytest.mark.slurm

LOCAL_CONF = Path(os.environ.get("SLURM_DIR", "/tmp/dqn_patrol_slurm")) / "etc" / "slurm.conf"
SWEEP_JOBS = ROOT / "cluster" / "slurm" / "sweep_jobs.py"
SUBDIR = "hydra.sweep.subdir=${variant.name}"


@pytest.fixture(scope="module")
def slurm_env() -> dict[str, str]:
    """The environment of a command that talks to the cluster (SLURM_CONF set), or a skip saying why not."""
    if shutil.which("sinfo") is None:
        pytest.skip("sinfo is not on PATH: no Slurm here (make slurm-up installs and starts a local cluster)")
    env = dict(os.environ)
    if "SLURM_CONF" not in env and LOCAL_CONF.is_file():
        env["SLURM_CONF"] = str(LOCAL_CONF)
    conf = Path(env.get("SLURM_CONF", "/etc/slurm/slurm.conf"))
    if not conf.is_file():
        pytest.skip(f"no Slurm cluster configured ({conf} does not exist): make slurm-up")
    if conf == LOCAL_CONF:  # the cluster of up.sh: down when its controller's pid file names no live process
        pid_file = LOCAL_CONF.parent.parent / "run" / "slurmctld.pid"
        pid = pid_file.read_text().strip() if pid_file.is_file() else ""
        if not (pid.isdigit() and Path(f"/proc/{pid}").exists()):
            pytest.skip("the Slurm cluster of cluster/slurm/up.sh is not up (no slurmctld running): make slurm-up")
    try:
        out = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True, timeout=15)
    except subprocess.TimeoutExpired:
        pytest.skip("the Slurm cluster is not up (sinfo timed out): make slurm-up")
    states = out.stdout.split()
    if out.returncode != 0 or not {"idle", "mixed", "allocated", "completing"} & set(states):
        reason = (out.stderr.strip().splitlines() or [f"node states {states}"])[-1]
        pytest.skip(f"the Slurm cluster is not up ({reason}; SLURM_CONF={env.get('SLURM_CONF')}): make slurm-up")
    return env


def sweep(env: dict[str, str], sweep_dir: Path, *overrides: str, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [PYTHON, "-m", "dqn_patrol.train", "-m", *overrides, "train.progress=false"]
    cmd += [f"hydra.sweep.dir={sweep_dir}", SUBDIR]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def start_sweep(env: dict[str, str], sweep_dir: Path, *overrides: str) -> subprocess.Popen:
    cmd = [PYTHON, "-m", "dqn_patrol.train", "-m", *overrides, "train.progress=false"]
    cmd += [f"hydra.sweep.dir={sweep_dir}", SUBDIR]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def job_states(env: dict[str, str], sweep_dir: Path) -> tuple[int, str]:
    out = subprocess.run([PYTHON, str(SWEEP_JOBS), str(sweep_dir), "--wait"], env=env, capture_output=True, text=True)
    return out.returncode, out.stdout + out.stderr


def slurm_ids(sweep_dir: Path) -> list[str]:
    return sorted(d.name for d in (sweep_dir / ".submitit").iterdir() if d.is_dir())


def not_time(metrics: dict) -> dict:
    """A run's metrics but its wall times (a name containing 'time' or ending in '_s')."""
    return {k: v for k, v in metrics.items() if "time" not in k and not k.endswith("_s")}


def runs(sweep_dir: Path) -> dict[str, Path]:
    """Run dir (relative to the sweep) -> its dir, for every run that wrote metrics.json."""
    return {str(m.parent.relative_to(sweep_dir)): m.parent for m in sorted(sweep_dir.glob("**/metrics.json"))}


def assert_same_runs(a: Path, b: Path) -> None:
    ra, rb = runs(a), runs(b)
    assert ra and sorted(ra) == sorted(rb)
    for name in ra:
        ma, mb = (json.loads((r[name] / "metrics.json").read_text()) for r in (ra, rb))
        assert not_time(ma) == not_time(mb), name
        np.testing.assert_array_equal(np.load(ra[name] / "losses.npy"), np.load(rb[name] / "losses.npy"))


def wait_running(env: dict[str, str], sweep_dir: Path, run_dir: Path, timeout: float = 60) -> str:
    """The Slurm id of the sweep's job once it runs and its run dir holds a checkpoint."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (sweep_dir / ".submitit").is_dir() and (run_dir / "checkpoint.pt").exists():
            (job,) = slurm_ids(sweep_dir)
            state = subprocess.run(["squeue", "-h", "-j", job, "-o", "%T"], env=env, capture_output=True, text=True)
            if state.stdout.strip() == "RUNNING":
                return job
        time.sleep(0.5)
    raise AssertionError(f"no running job with a checkpoint in {run_dir} after {timeout} s")


def test_a_slurm_sweep_gives_the_runs_of_a_local_one(slurm_env, tmp_path):
    overrides = ("variant=dqn,mu1e6", "seed=0", "train.num_seeds=2", "train.max_env_steps=3000")
    on_slurm = sweep(slurm_env, tmp_path / "slurm", *overrides, "hydra/launcher=slurm")
    assert on_slurm.returncode == 0, on_slurm.stderr[-3000:]
    local = sweep(slurm_env, tmp_path / "local", *overrides)
    assert local.returncode == 0, local.stderr[-3000:]
    rc, listing = job_states(slurm_env, tmp_path / "slurm")
    assert rc == 0 and listing.count("COMPLETED") == 2, listing  # one Slurm job per batched variant
    assert_same_runs(tmp_path / "slurm", tmp_path / "local")
    assert len(runs(tmp_path / "slurm")) == 4  # 2 variants x 2 seeds


# One mu = 0.5 run that never stops on its own before its budget: 20 s or so, cancelled after a few.
LONG = ("variant=mu05", "seed=0", "train.stop_on_loop=false", "train.max_env_steps=150000")


def test_a_cancelled_job_is_reported_cancelled_and_resumed_by_the_same_sweep(slurm_env, tmp_path):
    sweep_dir, run_dir = tmp_path / "slurm", tmp_path / "slurm" / "mu05"
    proc = start_sweep(slurm_env, sweep_dir, *LONG, "hydra/launcher=slurm")
    try:
        job = wait_running(slurm_env, sweep_dir, run_dir)
        time.sleep(3)
        subprocess.run(["scancel", job], env=slurm_env, check=True)
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode != 0
    assert f"Job {job} " in stderr and "(state: CANCELLED" in stderr, stderr[-3000:]  # Hydra's error names it
    rc, listing = job_states(slurm_env, sweep_dir)
    assert rc == 1 and "CANCELLED" in listing, listing
    log = (run_dir / "train.log").read_text()
    assert "interrupted (SIGTERM) at env step" in log  # the trainer saved on scancel's SIGTERM
    step = log.split("interrupted (SIGTERM) at env step ")[1].split(":")[0]
    assert not (run_dir / "metrics.json").exists()

    again = sweep(slurm_env, sweep_dir, *LONG, "hydra/launcher=slurm")
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"resuming {run_dir} at env step {step}" in (run_dir / "train.log").read_text()
    rc, listing = job_states(slurm_env, sweep_dir)
    assert rc == 0 and "COMPLETED" in listing, listing
    # Resumed exactly: the same run as one never interrupted.
    local = sweep(slurm_env, tmp_path / "local", *LONG)
    assert local.returncode == 0, local.stderr[-3000:]
    assert_same_runs(sweep_dir, tmp_path / "local")


@pytest.mark.slow
def test_a_job_killed_by_its_time_limit_is_reported_timeout_and_resumed(slurm_env, tmp_path):
    # About 2.5 minutes: the shortest Slurm time limit is a minute, enforced within 30 s after it.
    sweep_dir, run_dir = tmp_path / "slurm", tmp_path / "slurm" / "mu05"
    # At the time limit Slurm sends SIGTERM twice (to the job step and to the job, a few ms apart), which the
    # trainer takes as one request: it saves and stops. A periodic checkpoint every 5 s as well.
    endless = (*LONG[:3], "train.max_env_steps=5000000", "train.max_episodes=1000000", "train.checkpoint_every_s=5")
    first = sweep(slurm_env, sweep_dir, *endless, "hydra/launcher=slurm", "hydra.launcher.timeout_min=1")
    assert first.returncode != 0
    assert "(state: TIMEOUT)" in first.stderr, first.stderr[-3000:]
    rc, listing = job_states(slurm_env, sweep_dir)
    assert rc == 1 and "TIMEOUT" in listing, listing
    assert "interrupted" in (run_dir / "train.log").read_text()
    assert (run_dir / "checkpoint.pt").exists() and not (run_dir / "metrics.json").exists()
    # The same sweep resumes it, from a minute in (then it is cancelled: its budget would take minutes).
    proc = start_sweep(slurm_env, sweep_dir, *endless, "hydra/launcher=slurm")
    try:
        deadline = time.monotonic() + 60
        while not (resumed := re.search(r"resuming .* at env step (\d+)", (run_dir / "train.log").read_text())):
            assert time.monotonic() < deadline, "the rerun did not resume the timed-out run"
            time.sleep(0.5)
        assert int(resumed.group(1)) > 100000
    finally:
        ids = [i for i in slurm_ids(sweep_dir) if (sweep_dir / ".submitit" / i).is_dir()]
        subprocess.run(["scancel", *ids], env=slurm_env, check=False)
        proc.communicate(timeout=120)
