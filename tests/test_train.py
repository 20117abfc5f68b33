from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dqn_patrol.config import compose_config
from dqn_patrol.train import train
from tests.conftest import PYTHON, ROOT, SMALL_RING

TINY = ["train.max_env_steps=700", "train.stop_on_loop=false", "train.progress=false"]
METRIC_KEYS = {
    "operation_time_s",
    "total_training_steps",
    "final_loss",
    "loop_completed",
    "eval_loop_completed",
    "eval_path_length",
    "eval_collisions",
    "env_steps",
    "episodes",
    "seed",
    "variant",
    "mu",
    "convergence_step",
    "loss_at_convergence",
}


def cli(module: str, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, "-m", module, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_cli_smoke_run_writes_metrics_curves_and_checkpoint(tmp_path):
    run = tmp_path / "run"
    proc = cli("dqn_patrol.train", "mu=0.5", *TINY, "train.log_every=50", f"hydra.run.dir={run}")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics) >= METRIC_KEYS
    assert metrics["mu"] == 0.5 and metrics["variant"] == "changeable" and metrics["env_steps"] == 700
    # learning starts after 200 steps, then every 5th step: steps 205, 210, ..., 700
    assert metrics["total_training_steps"] == (700 - 200) // 5
    losses = np.load(run / "losses.npy")
    assert losses.shape == (metrics["total_training_steps"],) and np.isfinite(losses).all()
    assert metrics["final_loss"] == pytest.approx(float(losses[-100:].mean()), rel=1e-5)
    assert (run / "checkpoint.pt").is_file()
    assert list((run / "tb").glob("events.out.tfevents.*"))

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/loss", "train/episode_reward", "train/episode_length", "train/mu", "train/segment"} <= tags
    assert [e.step for e in acc.Scalars("train/loss")] == [50, 100]

    proc = cli("dqn_patrol.evaluate", str(run))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["segments"] == 16 and (run / "route.png").stat().st_size > 1000


def test_variants_set_mu_and_the_switch():
    assert compose_config(["variant=dqn"]).mu == 0.0
    assert compose_config(["variant=mu05"]).mu == 0.5
    cfg = compose_config(["variant=mu1e6"])
    assert cfg.mu == 1e-6 and cfg.variant.mu_switch_step is None
    cfg = compose_config([])
    assert cfg.variant.name == "changeable" and cfg.mu == 1e-6 and cfg.variant.mu_switch_step == 500
    assert compose_config(["mu=0.25"]).mu == 0.25


def test_changeable_mu_switches_to_zero_in_the_env(tmp_path):
    cfg = compose_config(["train.max_env_steps=400", "train.stop_on_loop=false", "train.progress=false"])
    cfg.variant.mu_switch_step = 10
    from dqn_patrol.train import Training

    trainer = Training(cfg, tmp_path)
    trainer.run()
    assert trainer.learner.learn_steps == 40 and trainer.seeds[0].env.mu == 0.0
    cfg.variant.mu_switch_step = 1000
    other = Training(cfg, tmp_path / "b")
    (tmp_path / "b").mkdir()
    other.run()
    assert other.seeds[0].env.mu == 1e-6


def test_same_seed_same_run_different_seed_different_run(tmp_path):
    def run(name: str, seed: int) -> tuple[dict, np.ndarray]:
        cfg = compose_config([f"seed={seed}", *TINY])
        (m,) = train(cfg, tmp_path / name)
        m.pop("operation_time_s")
        m.pop("first_greedy_loop_time_s")
        return m, np.load(tmp_path / name / "losses.npy")

    (m1, l1), (m2, l2), (_, l3) = run("a", 7), run("b", 7), run("c", 8)
    assert m1 == m2
    np.testing.assert_array_equal(l1, l2)
    assert not np.array_equal(l1, l3)


@pytest.mark.slow
def test_learning_default_changeable_run_patrols_ring30(tmp_path):
    """The issue's learning test: `python -m dqn_patrol.train` as it is, the greedy policy completes the loop."""
    (m,) = train(compose_config(["train.progress=false"]), tmp_path / "learn")
    assert m["eval_loop_completed"], m
    assert m["eval_collisions"] == 0 and m["eval_segments_reached"] == 16
    assert m["stop_reason"] == "greedy_loop_completed"


@pytest.mark.slow
def test_learning_on_an_unseen_small_map(tmp_path, write_map):
    path = write_map(SMALL_RING)
    (m,) = train(compose_config([f"env.map={path}", "env.segments=6", "train.progress=false"]), tmp_path / "small")
    assert m["eval_loop_completed"], m


def test_autograd_learner_follows_the_hand_path_from_the_cli(tmp_path):
    """`agent.autograd=true` trains with torch.autograd + torch.optim: the first learning steps' losses equal the
    hand path's to float32 rounding (later the runs drift apart, as any two float32 implementations do)."""
    args = ["variant=dqn", "train.max_env_steps=400", "train.stop_on_loop=false", "train.progress=false"]
    for name, extra in (("hand", []), ("autograd", ["agent.autograd=true"])):
        proc = cli("dqn_patrol.train", *args, *extra, f"hydra.run.dir={tmp_path / name}")
        assert proc.returncode == 0, proc.stderr
    hand, ref = (np.load(tmp_path / name / "losses.npy") for name in ("hand", "autograd"))
    assert len(hand) == len(ref) == 40
    np.testing.assert_allclose(ref[:10], hand[:10], rtol=1e-3)
