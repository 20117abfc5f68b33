"""``train.num_seeds=K``: K seeds in the one loop are K independent single runs (dqn_patrol/run/loop.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dqn_patrol.config import ALGOS, compose_config
from dqn_patrol.dqn import network
from dqn_patrol.evaluate import evaluate
from dqn_patrol.run.checkpoint import CheckpointError, load_checkpoint
from dqn_patrol.train import CHECKPOINT_FORMAT, Training, TrainingError, train
from tests.test_reliability import raw_points

TINY = ["train.max_env_steps=700", "train.stop_on_loop=false", "train.progress=false", "train.log_every=25"]
TINY += ["train.log_stats_every=50"]
TIMES = ("operation_time_s", "first_greedy_loop_time_s")  # wall seconds: the only keys a batch may change


def without_times(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in TIMES}


# ------------------------------------------------------------------------------------------- runs


def test_a_seed_in_a_batch_is_the_single_run_with_that_seed(tmp_path):
    """Seed 5 in a batch of 3 and the single run with seed 5: the same run."""
    batch = train(compose_config(["seed=3", "train.num_seeds=3", *TINY]), tmp_path / "batch")
    (single,) = train(compose_config(["seed=5", *TINY]), tmp_path / "single")
    assert [m["seed"] for m in batch] == [3, 4, 5]
    curves = {"batch": np.load(tmp_path / "batch" / "seed5" / "losses.npy")}
    curves["single"] = np.load(tmp_path / "single" / "losses.npy")
    assert len(curves["single"]) == (700 - 200) // 5
    np.testing.assert_array_equal(curves["batch"], curves["single"])  # bit for bit
    assert without_times(batch[2]) == without_times(single)
    # distinct seeds, distinct runs
    seed3, seed4 = (np.load(tmp_path / "batch" / f"seed{s}" / "losses.npy") for s in (3, 4))
    assert not np.allclose(seed3, seed4) and not np.allclose(seed4, curves["batch"])


def test_agents_stopping_early_leave_the_others_untouched(tmp_path):
    """max_episodes stops each agent at its own env step; the agents going on still match their single runs."""
    over = ["train.max_episodes=150", "train.stop_on_loop=false", "train.progress=false"]
    batch = train(compose_config(["train.num_seeds=3", *over]), tmp_path / "batch")
    steps = [m["env_steps"] for m in batch]
    assert len(set(steps)) == 3 and min(steps) != steps[-1], steps  # at different moments; rows shift up
    for m in batch:
        s = m["seed"]
        (single,) = train(compose_config([f"seed={s}", *over]), tmp_path / f"single{s}")
        assert m["stop_reason"] == "max_episodes" and m["episodes"] == 150
        assert without_times(m) == without_times(single)
        np.testing.assert_array_equal(
            np.load(tmp_path / "batch" / f"seed{s}" / "losses.npy"), np.load(tmp_path / f"single{s}" / "losses.npy")
        )
        state = load_checkpoint(tmp_path / "batch" / f"seed{s}" / "checkpoint.pt")
        assert state["seeds"][str(s)]["agent"]["learn_steps"] == m["total_training_steps"]  # frozen at its stop


def test_seed_dirs_hold_a_run_each_that_evaluate_loads(tmp_path):
    switch = ["variant.mu_switch_step=60"]  # mu changes at learning step 60: its curve must show it in the batch too
    cfg = compose_config(["train.num_seeds=2", *switch, *TINY])
    metrics = train(cfg, tmp_path)
    (single,) = train(compose_config([*switch, *TINY]), tmp_path / "single")
    for m in metrics:
        run = tmp_path / f"seed{m['seed']}"
        assert json.loads((run / "metrics.json").read_text()) == m
        assert set(m) == set(single)
        losses = np.load(run / "losses.npy")
        assert losses.shape == (m["total_training_steps"],) == (100,)
        assert m["operation_time_s"] > 0 and m["stop_reason"] == "max_env_steps"
        state = load_checkpoint(run / "checkpoint.pt")
        assert state["format"] == CHECKPOINT_FORMAT and state["finished"] and state["config"]["seed"] == m["seed"]
        seed_state = state["seeds"][str(m["seed"])]
        assert seed_state["progress"]["env_steps"] == 700 and seed_state["replay"] is None  # finished: no D

        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(str(run))
        acc.Reload()
        single_acc = EventAccumulator(str(tmp_path / "single"))
        single_acc.Reload()
        assert set(acc.Tags()["scalars"]) == set(single_acc.Tags()["scalars"])
        # x = the env step: learning steps 25, 50, ... come every 5 env steps after the first 200
        assert [e.step for e in acc.Scalars("train/loss")] == [325, 450, 575, 700]
        if m["seed"] == 0:  # the same seed's curves, tag by tag (segment and mu included)
            assert [e.value for e in acc.Scalars("train/mu")] == [pytest.approx(1e-6), 0.0]
            for tag in acc.Tags()["scalars"]:
                if tag == "train/env_steps_per_s":  # a wall-clock rate: its steps only (a batch runs two seeds)
                    assert [e.step for e in acc.Scalars(tag)] == [e.step for e in single_acc.Scalars(tag)]
                    continue
                assert [(e.step, e.value) for e in acc.Scalars(tag)] == [
                    (e.step, e.value) for e in single_acc.Scalars(tag)
                ], tag
    assert evaluate(tmp_path / "seed1")["segments"] == 16
    with pytest.raises(CheckpointError, match=r"a batch of seeds: evaluate one of .*seed0,seed1"):
        evaluate(tmp_path)  # the batch's own dir: pointed to its seeds
    assert (tmp_path / "seed1" / "route.png").is_file()
    # Started again: finished seeds are reported, not retrained; a missing seed trains alone, as before.
    assert train(cfg, tmp_path) == metrics
    shutil.rmtree(tmp_path / "seed1")
    again = train(cfg, tmp_path)
    assert again[0] == metrics[0] and without_times(again[1]) == without_times(metrics[1])
    (tmp_path / "seed1" / "checkpoint.pt").unlink()  # metrics.json without a finished run
    with pytest.raises(CheckpointError, match=r"holds metrics\.json but no checkpoint\.pt"):
        train(cfg, tmp_path)


def test_a_diverging_agent_fails_alone(tmp_path):
    """Seed 0's loss stops being finite: it gets no results, seed 1 finishes, and the batch reports the failure."""
    trainer = Training(compose_config(["train.num_seeds=2", *TINY]), tmp_path)
    for w, _ in trainer.learner.eval_layers:  # type: ignore[union-attr]
        w[0] *= 1e30  # agent 0's Q values overflow
    with pytest.raises(TrainingError, match=r"seed 0: loss became (nan|inf) at learning step 1 "):
        trainer.run()
    assert not (tmp_path / "seed0" / "metrics.json").exists()
    failed = json.loads((tmp_path / "seed0" / "failed.json").read_text())  # the reason, for the aggregation
    assert failed["seed"] == 0 and failed["reason"].startswith("diverged: loss became")
    assert json.loads((tmp_path / "seed1" / "metrics.json").read_text())["env_steps"] == 700


@pytest.mark.slow
def test_learning_every_agent_of_a_default_batch_patrols_ring30(tmp_path):
    """The default config, K=4: every agent completes the greedy loop, each exactly when its single run does."""
    metrics = train(compose_config(["train.num_seeds=4", "train.progress=false"]), tmp_path / "b")
    for m in metrics:
        assert m["greedy_loop_completed"] and m["stop_reason"] == "greedy_loop_completed", m
        assert m["greedy_collisions"] == 0 and m["greedy_segments_reached"] == 16
        assert 0.0 < m["final_loss"] < 0.1
    fastest = min(metrics, key=lambda m: m["env_steps"])
    (single,) = train(compose_config([f"seed={fastest['seed']}", "train.progress=false"]), tmp_path / "single")
    assert without_times(fastest) == without_times(single)
    # the first agent to stop was frozen there while the others went on
    assert len({m["total_training_steps"] for m in metrics}) == len(metrics)
    losses = np.load(Path(tmp_path / "b" / f"seed{fastest['seed']}" / "losses.npy"))
    assert losses.shape == (fastest["total_training_steps"],)


PRESETS = [a for a in ALGOS if a != "dqn"]  # every file of conf/algo/


@pytest.mark.parametrize(  # make test: rainbow_lite and rainbow, which hold every other preset's part
    "algo", [a if a.startswith("rainbow") else pytest.param(a, marks=pytest.mark.slow) for a in PRESETS]
)
def test_every_preset_batched_equals_its_single_runs(tmp_path, algo, monkeypatch):
    """Each extension preset: seed 1 in a batch of 2 is its single run, bit for bit (losses and metrics).

    The batch's minibatch activations (2 x 32 x 64) take torch's bias and ReLU, the single run's (1 x 32 x 64)
    numpy's, as a batch of 32 and its single runs do at the default threshold."""
    monkeypatch.setattr(network, "TORCH_ELEMENTWISE_MIN", 2 * 32 * 64)
    extra = [f"algo={algo}", "agent.tau=0.05"] if algo == "rainbow_lite" else [f"algo={algo}"]
    extra += ["agent.max_grad_norm=1.0"] if algo == "per" else []
    batch = train(compose_config(["train.num_seeds=2", *extra, *TINY]), tmp_path / "b")
    (single,) = train(compose_config(["seed=1", *extra, *TINY]), tmp_path / "s")
    assert without_times(batch[1]) == without_times(single)
    np.testing.assert_array_equal(
        np.load(tmp_path / "b" / "seed1" / "losses.npy"), np.load(tmp_path / "s" / "losses.npy")
    )
    vanilla = np.load(tmp_path / "s" / "losses.npy")
    train(compose_config(["seed=1", *TINY]), tmp_path / "plain")
    assert not np.array_equal(vanilla, np.load(tmp_path / "plain" / "losses.npy"))  # the option does something


@pytest.mark.parametrize("shaping", ["potential", "progress"])
def test_reward_shaping_batched_equals_its_single_runs(tmp_path, shaping):
    """The vector env's shaping term is the env's, bit for bit: seed 1 of a batch is its single run."""
    extra = [f"reward.shaping={shaping}", "mu=0.5"]
    batch = train(compose_config(["train.num_seeds=2", *extra, *TINY]), tmp_path / "b")
    (single,) = train(compose_config(["seed=1", *extra, *TINY]), tmp_path / "s")
    assert without_times(batch[1]) == without_times(single)
    np.testing.assert_array_equal(
        np.load(tmp_path / "b" / "seed1" / "losses.npy"), np.load(tmp_path / "s" / "losses.npy")
    )
    train(compose_config(["seed=1", "mu=0.5", *TINY]), tmp_path / "plain")
    assert not np.array_equal(np.load(tmp_path / "s" / "losses.npy"), np.load(tmp_path / "plain" / "losses.npy"))


TUTORIAL = ["agent.rmsprop_init=1", "agent.init=tutorial", "agent.hidden=[10]", "agent.mask_terminal=false"]
EVERY_OPTION = ["algo=rainbow_lite", "agent.tau=0.05", "agent.max_grad_norm=1.0", "agent.mask_terminal=false"]


@pytest.mark.parametrize(
    ("k", "extra", "kill_at"),
    [
        pytest.param(3, ["algo=dqn"], 3, marks=pytest.mark.slow),  # make test: the cases every option covers
        (3, EVERY_OPTION, 3),
        pytest.param(3, EVERY_OPTION, None, marks=pytest.mark.slow),
        pytest.param(1, EVERY_OPTION, 3, marks=pytest.mark.slow),
        (2, TUTORIAL, 1),  # killed at the fresh start: RMSprop's v = 1 is saved before any step
        # the torch path with NoisyNet's noise and stream, C51 and the sum tree in the checkpoint
        pytest.param(2, ["algo=rainbow", "train.max_env_steps=2500"], 4, marks=pytest.mark.slow),
    ],
)
def test_a_run_resumes_exactly_from_its_checkpoint(tmp_path, k, extra, kill_at):
    """Stopped right after a checkpoint (with n-step returns, priorities, Polyak targets and clipping on), a batch
    or a single run resumes to the uninterrupted run; seeds that finished before the stop are reported."""
    over = [*extra, f"train.num_seeds={k}", "train.max_episodes=150", "train.stop_on_loop=false"]
    over += ["train.progress=false", "train.checkpoint_every=300", "train.log_every=20", "train.log_stats_every=40"]
    ref = train(compose_config(over), tmp_path / "ref")
    stops = sorted(m["env_steps"] for m in ref)
    if kill_at is None:  # the first checkpoint after a seed has stopped, before the last one stops
        kill_at = stops[0] // 300 + 2  # save n is at env step 300 (n - 1)
        assert 300 * (kill_at - 1) < stops[-1], stops
    run = Training(compose_config(over), tmp_path / "run")
    real_save = run.save
    calls = {"n": 0}

    def save_then_die() -> None:
        real_save()
        calls["n"] += 1
        if calls["n"] == kill_at:  # the fresh-start checkpoint, then env steps 300, 600, ...
            raise KeyboardInterrupt

    run.save = save_then_die  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        run.run()
    finished_before = len(run.results)
    resumed = train(compose_config(over), tmp_path / "run")
    assert [without_times(m) for m in resumed] == [without_times(m) for m in ref]
    for m in ref:
        d = f"seed{m['seed']}" if k > 1 else ""
        ours, theirs = (np.load(tmp_path / name / d / "losses.npy") for name in ("run", "ref"))
        np.testing.assert_array_equal(ours, theirs)
        points = raw_points(tmp_path / "run" / d)  # the raw event files: each point once, as in the reference
        assert sorted(points) == sorted(raw_points(tmp_path / "ref" / d)) and len(points) == len(set(points))
    if k > 1:
        assert not (tmp_path / "run" / "checkpoint.pt").exists()  # every seed is in its own dir
    if k > 1 and 300 * (kill_at - 1) > stops[0]:
        assert 1 <= finished_before < k  # some seeds stopped before the kill: reported, the others resumed
