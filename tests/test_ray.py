"""A sweep on a real Ray cluster (hydra/launcher=ray_cluster, marker ``ray``): the same runs as the basic launcher.

Needs the ray extra and the local cluster of cluster/ray/up.sh (``make test-ray`` installs the one and expects the
other: ``make ray-up``); skipped without either. The cluster's environment (address, token, loopback switch) comes
from cluster/ray/env.sh, as for any shell that runs a sweep on it.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import PYTHON, ROOT

pytestmark = pytest.mark.ray

SWEEP = ["variant=dqn,mu05", "seed=0", "train.num_seeds=2", "train.max_env_steps=3000", "train.progress=false"]
RUNS = {f"{variant}/seed{seed}" for variant in ("dqn", "mu05") for seed in (0, 1)}


def cluster_env() -> dict[str, str]:
    """This process's environment plus what cluster/ray/env.sh exports."""
    out = subprocess.run(
        ["bash", "-c", "source cluster/ray/env.sh && env -0"], cwd=ROOT, capture_output=True, check=True, timeout=30
    ).stdout.decode()
    return dict(line.split("=", 1) for line in out.split("\0") if "=" in line)


@pytest.fixture(scope="module")
def env() -> dict[str, str]:
    pytest.importorskip("ray", reason="the ray extra is not installed (make test-ray installs it)")
    pytest.importorskip(
        "hydra_plugins.hydra_ray_launcher", reason="hydra-ray-launcher is not installed (the ray extra)"
    )
    env = cluster_env()
    host, port = env["DQN_PATROL_RAY_ADDRESS"].rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=2).close()
    except OSError:
        pytest.skip(f"no Ray cluster at {host}:{port} (make ray-up starts one)")
    # Something listens there: it must be a cluster this client can use (the token, the same Ray).
    status = subprocess.run(
        [PYTHON, "-m", "ray.scripts.scripts", "status", "--address", env["DQN_PATROL_RAY_ADDRESS"]],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert status.returncode == 0 and "Active:" in status.stdout, status.stdout + status.stderr[-2000:]
    return env


def sweep(env: dict[str, str], launcher: str, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", "-m", f"hydra/launcher={launcher}", *SWEEP, f"hydra.sweep.dir={out}",
         "hydra.sweep.subdir=${variant.name}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def results(sweep_dir: Path) -> dict[str, tuple[dict, np.ndarray]]:
    """Each run's metrics.json (less its wall-clock times) and loss curve, by ``variant/seed<s>``."""
    found = {}
    for path in sweep_dir.rglob("metrics.json"):
        metrics = {k: v for k, v in json.loads(path.read_text()).items() if "time" not in k}
        found[str(path.parent.relative_to(sweep_dir))] = (metrics, np.load(path.parent / "losses.npy"))
    return found


def test_a_sweep_on_the_ray_cluster_trains_the_same_runs_as_the_basic_launcher(env, tmp_path):
    on_ray = sweep(env, "ray_cluster", tmp_path / "ray")
    assert on_ray.returncode == 0, on_ray.stdout[-2000:] + on_ray.stderr[-3000:]
    # The jobs ran as Ray tasks (Ray prefixes what a task prints with its name), not in this process.
    assert "(_run_job pid=" in on_ray.stdout + on_ray.stderr
    launcher = yaml.safe_load((tmp_path / "ray" / "multirun.yaml").read_text())["hydra"]["launcher"]
    assert launcher["_target_"] == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"

    basic = sweep({**os.environ}, "basic", tmp_path / "basic")
    assert basic.returncode == 0, basic.stderr[-3000:]

    ray_runs, basic_runs = results(tmp_path / "ray"), results(tmp_path / "basic")
    assert set(ray_runs) == set(basic_runs) == RUNS
    for run in sorted(RUNS):
        (ray_metrics, ray_losses), (basic_metrics, basic_losses) = ray_runs[run], basic_runs[run]
        assert ray_metrics == basic_metrics, run
        assert np.array_equal(ray_losses, basic_losses), run
