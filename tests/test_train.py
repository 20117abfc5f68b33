from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dqn_patrol.config import ConfigError, compose_config, default_run_dir, validate
from dqn_patrol.train import train
from tests.conftest import PYTHON, ROOT, SMALL_RING

TINY = ["train.max_env_steps=700", "train.stop_on_loop=false", "train.progress=false"]
METRIC_KEYS = {
    "operation_time_s",
    "total_training_steps",
    "final_loss",
    "greedy_loop_completed",
    "greedy_path_length",
    "greedy_collisions",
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
    proc = cli(
        "dqn_patrol.train", "mu=0.5", *TINY, "train.log_every=25", "train.log_stats_every=50", f"hydra.run.dir={run}"
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics) >= METRIC_KEYS
    # mu=0.5 is Table 2's constant mu = 0.5 column, filed under its name (not the default variant's schedule)
    assert metrics["mu"] == 0.5 and metrics["variant"] == "mu05" and metrics["mu_switch_step"] is None
    assert metrics["env_steps"] == 700
    assert "mu05: constant mu = 0.5" in proc.stdout and f"run dir {run}" in proc.stdout
    assert "run dir" in (run / "train.log").read_text()
    # learning starts after 200 steps, then every 5th step: steps 205, 210, ..., 700
    assert metrics["total_training_steps"] == (700 - 200) // 5
    losses = np.load(run / "losses.npy")
    assert losses.shape == (metrics["total_training_steps"],) and np.isfinite(losses).all()
    assert metrics["final_loss"] == pytest.approx(float(losses[-100:].mean()), rel=1e-5)
    assert (run / "checkpoint.pt").is_file()
    assert list(run.glob("events.out.tfevents.*")) and not (run / "tb").exists()  # TensorBoard names it by its dir

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/loss", "train/episode_reward", "train/episode_length", "train/mu", "train/segment"} <= tags
    # x = the env step of learning steps 25, 50, ... (every 5 env steps after 200)
    assert [e.step for e in acc.Scalars("train/loss")] == [325, 450, 575, 700]
    assert [e.step for e in acc.Scalars("train/mu")] == [450, 700]
    assert [(e.step, e.value) for e in acc.Scalars("train/learning_steps")] == [(450, 50.0), (700, 100.0)]

    proc = cli("dqn_patrol.evaluate", str(run))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["segments"] == 16 and (run / "route.png").stat().st_size > 1000


def test_variants_set_mu_and_the_switch():
    assert compose_config(["variant=dqn"]).variant.mu == 0.0
    assert compose_config(["variant=mu05"]).variant.mu == 0.5
    cfg = compose_config(["variant=mu1e6"])
    assert cfg.variant.mu == 1e-6 and cfg.variant.mu_switch_step is None
    cfg = compose_config([])
    assert cfg.variant.name == "changeable" and cfg.variant.mu == 1e-6 and cfg.variant.mu_switch_step == 500
    # mu=X is a constant mu, whatever the variant; it takes Table 2's name where it is one of its columns
    for override, name in (("mu=0.5", "mu05"), ("mu=0", "dqn"), ("mu=1e-6", "mu1e6"), ("mu=0.25", "mu0.25")):
        for variant in ([], ["variant=changeable"]):
            v = compose_config([override, *variant]).variant
            assert (v.name, v.mu, v.mu_switch_step) == (name, float(override[3:]), None), (override, variant)
    v = compose_config(["variant.mu=0.5"]).variant  # the changeable schedule from another start
    assert (v.name, v.mu, v.mu_switch_step) == ("changeable", 0.5, 500)
    # a constant mu and its Table 2 column are one config, so either command continues the other's run
    assert compose_config(["mu=0.5"]) == compose_config(["variant=mu05"])
    assert compose_config(["mu=0.1234567"]).variant.name == "mu0.1234567"  # exact, not rounded
    with pytest.raises(ConfigError, match=r"^mu=0\.5 with variant\.mu_switch_step=100: a number for mu"):
        compose_config(["mu=0.5", "variant.mu_switch_step=100"])
    for mu in ("-3", "nan", "2"):
        with pytest.raises(ConfigError, match=r"^mu="):
            validate(compose_config([f"mu={mu}"]))


def test_a_run_likely_to_use_its_whole_budget_says_so():
    from dqn_patrol.train import budget_note

    # ring30 at gamma 0.9: the exact optimum stops reaching targets at mu = 1 - gamma = 0.1 (tests/test_optimum.py)
    note = budget_note(compose_config(["mu=0.5"]))
    assert note and "at mu = 0.5, gamma = 0.9 the optimal policy (exact value iteration" in note
    assert "loiters on a cycle of cells in segment 0" in note and "up to 2,000,000" in note
    assert all(len(line) < 100 for line in note.splitlines())
    assert budget_note(compose_config(["mu=0.11"]))  # just above 1 - gamma
    assert "train.max_env_steps=5000" in (budget_note(compose_config(["mu=0.5", "train.max_env_steps=5000"])) or "")
    for quiet in (
        [],  # changeable: a schedule
        ["mu=0"],
        ["mu=0.09"],  # below 1 - gamma: the optimal patrol completes the loop
        ["mu=0.5", "train.stop_on_loop=false"],
        ["mu=0.5", "reward.shaping=progress"],  # a potential, not a bonus: the optimum is mu = 0's
    ):
        assert budget_note(compose_config(quiet)) is None, quiet


def test_the_run_dir_is_named_by_the_command():
    assert default_run_dir([]) == Path("outputs/changeable/seed0")
    assert default_run_dir(["mu=0.5"]) == Path("outputs/mu05/seed0")
    assert default_run_dir(["seed=3", "agent.lr=0.001", "mu=0.25"]) == Path("outputs/mu0.25/agent.lr=0.001/seed3")
    # how a run is shown or saved does not move it: the same run continues
    assert default_run_dir(["train.progress=false", "train.checkpoint_every_s=5"]) == Path("outputs/changeable/seed0")
    assert default_run_dir(["env.map=maps/my map.txt"]) == Path("outputs/changeable/env.map=maps_my map.txt/seed0")


def test_a_long_run_dir_name_is_cut_and_keeps_a_hash():
    many = [f"agent.hidden=[{w},{w}]" for w in (100, 101)][:1] + [f"env.map_seed={i}" for i in (1,)]
    many += ["agent.lr=0.00123456789", "agent.batch_size=17", "agent.memory_size=12345", "agent.gamma=0.912345"]
    many += ["agent.replace_target_iter=123", "agent.learn_every=4", "agent.learn_start=321", "env.obstacles=11"]
    a = default_run_dir(many)
    b = default_run_dir([*many[:-1], "env.obstacles=13"])
    assert a != b and len(a.parts[-2]) <= 100 and a.parts[-2].startswith("agent.")  # distinct, short, readable


def test_a_timed_checkpoint_changes_nothing_and_an_interruption_pickles(tmp_path, monkeypatch):
    import pickle
    import time

    import dqn_patrol.run.session as session
    from dqn_patrol.run.loop import Training
    from dqn_patrol.run.session import Interrupted

    monkeypatch.setattr(session, "SAVE_COST_FACTOR", 0)  # saves as often as checkpoint_every_s asks

    over = ["variant=dqn", *TINY]
    (ref,) = train(compose_config([*over, "train.checkpoint_every_s=null"]), tmp_path / "ref")
    run = Training(compose_config([*over, "train.checkpoint_every_s=1e-9"]), tmp_path / "timed")
    saves = {"n": 0}
    real = run.save

    def counted() -> None:
        saves["n"] += 1
        real()

    run.save = counted  # type: ignore[method-assign]
    (timed,) = run.run()
    assert saves["n"] >= 7  # checked every 100 env steps of 700: a timed save each time, then the fresh start
    run.saved_at, run.save_s = time.perf_counter() - 10.0, 1.0
    assert run._save_due()
    monkeypatch.setattr(session, "SAVE_COST_FACTOR", 50)  # a save of 1 s: the next one waits 50 s, not 1e-9 s
    assert not run._save_due()
    times = ("operation_time_s", "first_greedy_loop_time_s")
    assert {k: v for k, v in timed.items() if k not in times} == {k: v for k, v in ref.items() if k not in times}
    stop = pickle.loads(pickle.dumps(Interrupted(2, tmp_path, 100)))
    assert (stop.signum, stop.run_dir, stop.env_steps) == (2, tmp_path, 100) and "SIGINT" in str(stop)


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
    """The learning test: `python -m dqn_patrol.train` as it is, the greedy policy completes the loop."""
    (m,) = train(compose_config(["train.progress=false"]), tmp_path / "learn")
    assert m["greedy_loop_completed"], m
    assert m["greedy_collisions"] == 0 and m["greedy_segments_reached"] == 16
    assert m["stop_reason"] == "greedy_loop_completed"


@pytest.mark.slow
def test_learning_on_an_unseen_small_map(tmp_path, write_map):
    path = write_map(SMALL_RING)
    (m,) = train(compose_config([f"env.map={path}", "env.segments=6", "train.progress=false"]), tmp_path / "small")
    assert m["greedy_loop_completed"], m


@pytest.mark.slow  # the maths against autograd is checked in-process by tests/test_learner.py
def test_autograd_learner_follows_the_hand_path_from_the_cli(tmp_path):
    """`agent.autograd=true` trains on the torch path (torch.autograd): the first learning steps' losses equal the
    hand path's to float32 rounding (later the runs drift apart, as any two float32 implementations do)."""
    args = ["variant=dqn", "train.max_env_steps=400", "train.stop_on_loop=false", "train.progress=false"]
    for name, extra in (("hand", []), ("autograd", ["agent.autograd=true"])):
        proc = cli("dqn_patrol.train", *args, *extra, f"hydra.run.dir={tmp_path / name}")
        assert proc.returncode == 0, proc.stderr
    hand, ref = (np.load(tmp_path / name / "losses.npy") for name in ("hand", "autograd"))
    assert len(hand) == len(ref) == 40
    np.testing.assert_allclose(ref[:10], hand[:10], rtol=1e-3)


def test_the_tutorial_code_s_initialisation_and_rmsprop_start(tmp_path):
    """agent.init=tutorial draws N(0, 0.3) weights and 0.1 biases; agent.rmsprop_init=1 starts v at 1, in the hand
    numpy fast path and on the torch path alike (their first losses agree to float32 rounding)."""
    from dqn_patrol.dqn.learner import Learner
    from dqn_patrol.run.loop import make_env

    cfg = compose_config(["agent.init=tutorial", "agent.hidden=[10]"])
    env = make_env(cfg)
    views = Learner(cfg.agent, env.obs_dim, env.n_actions, [0]).views
    weights = np.concatenate([v.numpy().ravel() for name, v in views.items() if name.endswith("weight")])
    assert abs(weights.std() - 0.3) < 0.02 and all(
        (v.numpy() == np.float32(0.1)).all() for name, v in views.items() if name.endswith("bias")
    )
    over = ["agent.rmsprop_init=1", "agent.init=tutorial", "agent.hidden=[10]", "variant=dqn", *TINY]
    losses = {}
    for name, extra in (("hand", []), ("autograd", ["agent.autograd=true"]), ("v0", ["agent.rmsprop_init=0"])):
        train(compose_config([*over, *extra]), tmp_path / name)
        losses[name] = np.load(tmp_path / name / "losses.npy")
    np.testing.assert_allclose(losses["hand"][:10], losses["autograd"][:10], rtol=1e-4)
    assert not np.allclose(losses["hand"][1:10], losses["v0"][1:10])  # the start of v changes the updates


def test_the_burst_writer_hands_every_point_over_in_order_and_drains_on_flush_and_close():
    from dqn_patrol.run.record import BurstWriter

    class Fake:
        def __init__(self) -> None:
            self.points: list[tuple[str, float, int]] = []
            self.flushed = self.closed = 0

        def add_scalar(self, tag: str, value: float, step: int) -> None:
            self.points.append((tag, value, step))

        def flush(self) -> None:
            self.flushed += 1

        def close(self) -> None:
            self.closed += 1

    fake = Fake()
    w = BurstWriter(fake)
    sent = [(f"t{i % 3}", float(i), i) for i in range(BurstWriter.BURST + 5)]
    for point in sent[: BurstWriter.BURST - 1]:
        w.add_scalar(*point)
    assert fake.points == []  # held until a burst is full
    w.add_scalar(*sent[BurstWriter.BURST - 1])
    assert fake.points == sent[: BurstWriter.BURST]
    for point in sent[BurstWriter.BURST : BurstWriter.BURST + 2]:
        w.add_scalar(*point)
    w.flush()  # a checkpoint: every point so far reaches the file writer
    assert fake.points == sent[: BurstWriter.BURST + 2] and fake.flushed == 1
    for point in sent[BurstWriter.BURST + 2 :]:
        w.add_scalar(*point)
    w.close()
    assert fake.points == sent and fake.closed == 1


# ------------------------------------------------------------------------------- RL Zoo's knobs (SB3's names)


def test_the_linear_epsilon_schedule_is_sb3s():
    """SB3's get_linear_fn(1.0, 0.05, 0.1) over 1,000 steps: a random action with probability 1 at step 0, 0.525 half
    way through the fraction, 0.05 from its end on; without a fraction, Table 1's constant."""
    from dqn_patrol.schedule import greedy_probability

    def random_p(step: int) -> float:
        return 1.0 - greedy_probability(step, 0.9, 0.1, 1.0, 0.05, 1000)

    assert random_p(0) == 1.0 and random_p(50) == pytest.approx(0.525) and random_p(100) == pytest.approx(0.05)
    assert random_p(101) == random_p(999) == pytest.approx(0.05)
    assert greedy_probability(500, 0.9, None, 1.0, 0.05, 1000) == 0.9
    with pytest.raises(ConfigError, match=r"^agent\.exploration_fraction=0\.5: a fraction of train\.max_env_steps"):
        validate(compose_config(["agent.exploration_fraction=0.5"]))
    with pytest.raises(ConfigError, match=r"^agent\.gradient_steps=0: must be >= 1$"):
        validate(compose_config(["agent.gradient_steps=0"]))


def test_gradient_steps_and_a_target_period_in_env_steps(tmp_path):
    """gradient_steps=3 takes three learning steps in each learning period; target_update_env_steps=50 copies
    Target_net every 50 env steps, whatever the learning steps (SB3's target_update_interval)."""
    from dqn_patrol.run.loop import Training

    over = ["variant=dqn", "train.max_env_steps=1000", "train.stop_on_loop=false", "train.progress=false"]
    (m,) = train(compose_config([*over, "agent.gradient_steps=3"]), tmp_path / "g3")
    assert m["total_training_steps"] == 3 * (1000 - 200) // 5
    run = Training(compose_config([*over, "agent.target_update_env_steps=50", "agent.learn_every=7"]), tmp_path / "t")
    real_sync, synced_at = run.learner.sync_target, []

    def sync() -> None:
        synced_at.append(run.env_steps)
        real_sync()

    run.learner.sync_target = sync  # type: ignore[method-assign]
    run.run()
    assert synced_at == list(range(50, 1001, 50))  # never at the learning steps' own period


@pytest.mark.slow
def test_the_knobs_batched_equal_their_single_runs_and_resume_exactly(tmp_path):
    knobs = ["agent.gradient_steps=2", "agent.target_update_env_steps=40", "agent.exploration_fraction=0.3"]
    knobs += ["agent.exploration_final_eps=0.02", "agent.optimizer=adam", "agent.learn_every=4"]
    over = [*knobs, "variant=dqn", "train.max_env_steps=1500", "train.stop_on_loop=false", "train.progress=false"]
    batch = train(compose_config([*over, "train.num_seeds=2"]), tmp_path / "b")
    (single,) = train(compose_config([*over, "seed=1"]), tmp_path / "s")
    times = ("operation_time_s", "first_greedy_loop_time_s")
    assert {k: v for k, v in batch[1].items() if k not in times} == {k: v for k, v in single.items() if k not in times}
    np.testing.assert_array_equal(
        np.load(tmp_path / "b" / "seed1" / "losses.npy"), np.load(tmp_path / "s" / "losses.npy")
    )
    from dqn_patrol.run.loop import Training

    run = Training(compose_config([*over, "seed=1", "train.checkpoint_every=500"]), tmp_path / "r")
    real_save, calls = run.save, [0]

    def save_then_die() -> None:
        real_save()
        calls[0] += 1
        if calls[0] == 2:  # the checkpoint at env step 500, inside the schedule
            raise KeyboardInterrupt

    run.save = save_then_die  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        run.run()
    (resumed,) = train(compose_config([*over, "seed=1", "train.checkpoint_every=500"]), tmp_path / "r")
    np.testing.assert_array_equal(np.load(tmp_path / "r" / "losses.npy"), np.load(tmp_path / "s" / "losses.npy"))
    assert resumed["total_training_steps"] == single["total_training_steps"]


def test_a_misspelt_key_gets_a_did_you_mean_and_lines_read_as_text(tmp_path):
    from dqn_patrol.api import end_line

    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", "train.max_env_step=10"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "train.max_env_step: no such config key (did you mean train.max_env_steps? " in proc.stderr
    (m,) = train(compose_config(["env.segments=1", "train.max_env_steps=300", "train.progress=false"]), tmp_path)
    assert end_line(compose_config([]), m).endswith(f"final loss {m['final_loss']:.4g}")
    from dqn_patrol.api import start_line

    assert "with 1 segment;" in start_line(compose_config(["env.segments=1"]), tmp_path)


def test_the_progress_bar_counts_env_steps_after_a_resume_between_two_shows(tmp_path):
    """A run resumed at env step 1,080 shows 1,100 at its next show (every 100 steps), not 1,180, and ends at its
    total instead of beyond it."""
    import io

    from tqdm import tqdm

    from dqn_patrol.run.loop import Training

    run = Training(compose_config(["train.max_env_steps=1200", "train.progress=false"]), tmp_path)
    run.active = list(run.seeds)
    run.env_steps = 1080
    bar = tqdm(total=1200, initial=1080, file=io.StringIO())
    for step in (1100, 1200):
        run.env_steps = step
        run._show(bar)
        assert bar.n == step
