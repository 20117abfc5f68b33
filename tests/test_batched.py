"""``train.num_seeds=K``: K agents in one batch are K independent single runs (dqn_patrol/batched.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dqn_patrol.agent import DQNAgent
from dqn_patrol.backprop import q_values
from dqn_patrol.batched import BatchedReplay, BatchedTrainer, train_batched
from dqn_patrol.checkpoint import CheckpointError, load_checkpoint
from dqn_patrol.config import compose_config
from dqn_patrol.evaluate import evaluate
from dqn_patrol.learner import StackedLearner
from dqn_patrol.networks import QNetwork
from dqn_patrol.replay import Batch, ReplayMemory
from dqn_patrol.train import CHECKPOINT_FORMAT, TrainingError, train

TINY = ["train.max_env_steps=700", "train.stop_on_loop=false", "train.progress=false", "train.log_every=50"]
TIMES = ("operation_time_s", "first_greedy_loop_time_s")  # wall seconds: the only keys a batch may change


def without_times(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in TIMES}


def agents(k: int, obs_dim: int = 6, seed: int = 0) -> list[DQNAgent]:
    out = []
    for i in range(k):
        torch.manual_seed(seed + i)
        out.append(
            DQNAgent(
                obs_dim=obs_dim,
                n_actions=3,
                hidden=[8, 5],
                lr=0.01,
                gamma=0.9,
                epsilon_greedy=0.9,
                replace_target_iter=3,
                optimizer="rmsprop",
                rng=np.random.default_rng(i),
            )
        )
    return out


def random_batch(k: int, b: int = 4, obs_dim: int = 6, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        rng.normal(size=(k, b, obs_dim)).astype(np.float32),
        rng.integers(0, 3, size=(k, b)),
        rng.normal(size=(k, b)).astype(np.float32),
        rng.normal(size=(k, b, obs_dim)).astype(np.float32),
        rng.random((k, b)) < 0.3,
    )


# ------------------------------------------------------------------------------------------- units


def learner(k: int, seed: int = 0) -> StackedLearner:
    nets = [agent.eval_net for agent in agents(k, seed=seed)]
    return StackedLearner(nets, optimizer="rmsprop", lr=0.01, gamma=0.9, replace_target_iter=3)


def test_stacked_forward_is_each_qnetwork():
    torch.manual_seed(0)
    nets = [QNetwork(6, 3, [8, 5]) for _ in range(3)]
    stacked = StackedLearner(nets, optimizer="sgd", lr=0.1, gamma=0.9, replace_target_iter=3)
    x = torch.randn(3, 4, 6)
    q = q_values(stacked.eval_layers, x.numpy())
    for k, net in enumerate(nets):
        torch.testing.assert_close(torch.from_numpy(q[k]), net(x[k]).detach())


def test_learning_step_of_one_agent_ignores_the_others_data():
    """Perturbing agent 0's minibatch changes agent 0's step only; agents 1 and 2 stay bit-identical."""
    batch = random_batch(3)
    bad = batch._replace(rewards=batch.rewards.copy())
    bad.rewards[0] *= 100.0
    a, b = learner(3), learner(3)
    for _ in range(4):  # crosses a Target_net sync
        la, lb = a.learn(*batch), b.learn(*bad)
    assert la[0] != lb[0] and np.array_equal(la[1:], lb[1:])
    for (wa, ba), (wb, bb) in zip(a.eval_layers, b.eval_layers, strict=True):
        assert not np.array_equal(wa[0], wb[0])
        assert np.array_equal(wa[1:], wb[1:]) and np.array_equal(ba[1:], bb[1:])


def test_each_agent_steps_like_its_own_dqn_agent_bit_for_bit():
    """Agent k of a batch takes exactly the learning steps DQNAgent k takes on the same minibatches, also after
    agents leave the batch (keep) and in every optimizer."""
    for optimizer in ("rmsprop", "adam", "sgd"):
        singles = agents(4)
        nets = [a.eval_net for a in agents(4)]
        for a in singles:  # agents() builds RMSprop agents; rebuild the learners with this optimizer
            a.learner = StackedLearner([a.eval_net], optimizer=optimizer, lr=0.01, gamma=0.9, replace_target_iter=3)
        batched = StackedLearner(nets, optimizer=optimizer, lr=0.01, gamma=0.9, replace_target_iter=3)
        rows = [0, 1, 2, 3]
        for step in range(9):
            if step == 5:
                rows = [3, 1]  # agents 0 and 2 stop; the others go on
                batched.keep(rows)
            batch = random_batch(4, seed=step)
            losses = batched.learn(*(x[rows] for x in batch))
            for j, k in enumerate(rows):
                assert losses[j] == singles[k].learn(Batch(*(x[k] for x in batch)))
        for j, k in enumerate(rows):
            for name, value in batched.net_state(j).items():
                assert torch.equal(value, singles[k].learner.net_state(0)[name])  # type: ignore[union-attr]


def test_replay_memories_are_kept_apart():
    replay = BatchedReplay(3, capacity=4, obs_dim=2)
    rows = np.arange(3)
    for t in range(6):  # wraps round
        obs = np.array([[t, k] for k in range(3)], dtype=np.float32)
        replay.add(rows, obs, [k for k in range(3)], [float(10 * k + t) for k in range(3)], obs + 1, [t == 5] * 3)
    assert replay.size == 4 and replay.pos == 2
    batch = replay.sample(rows, [np.random.default_rng(k) for k in range(3)], 16)
    assert batch.obs.shape == (3, 16, 2) and batch.actions.shape == (3, 16)
    for k in range(3):
        assert (batch.obs[k, :, 1] == k).all() and (batch.actions[k] == k).all()
        np.testing.assert_array_equal(batch.rewards[k], 10 * k + batch.obs[k, :, 0])
    # agent k's minibatch is the one its own ReplayMemory (a view of its column) samples with its generator
    alone = ReplayMemory(4, 2, np.random.default_rng(2), storage=replay.storage(2))
    alone.pos, alone.size = replay.pos, replay.size
    for field, expected in zip(batch, alone.sample(16), strict=True):
        np.testing.assert_array_equal(field[2], expected)


# ------------------------------------------------------------------------------------------- runs


def test_a_seed_in_a_batch_is_the_single_run_with_that_seed(tmp_path):
    """Seed 5 alone, seed 5 in a batch of 3 and the single-agent Trainer with seed 5: the same run."""
    alone = train_batched(compose_config(["seed=5", "train.num_seeds=1", *TINY]), tmp_path / "alone")
    batch = train_batched(compose_config(["seed=3", "train.num_seeds=3", *TINY]), tmp_path / "batch")
    single = train(compose_config(["seed=5", *TINY]), tmp_path / "single")
    assert [m["seed"] for m in batch] == [3, 4, 5]
    curves = {name: np.load(tmp_path / name / "seed5" / "losses.npy") for name in ("alone", "batch")}
    curves["single"] = np.load(tmp_path / "single" / "losses.npy")
    assert len(curves["single"]) == (700 - 200) // 5
    for name in ("alone", "batch"):
        np.testing.assert_array_equal(curves[name], curves["single"])  # bit for bit
    assert without_times(alone[0]) == without_times(batch[2]) == without_times(single)
    # distinct seeds, distinct runs
    seed3, seed4 = (np.load(tmp_path / "batch" / f"seed{s}" / "losses.npy") for s in (3, 4))
    assert not np.allclose(seed3, seed4) and not np.allclose(seed4, curves["batch"])


def test_agents_stopping_early_leave_the_others_untouched(tmp_path):
    """max_episodes stops each agent at its own env step; the agents going on still match their single runs."""
    over = ["train.max_episodes=150", "train.stop_on_loop=false", "train.progress=false"]
    batch = train_batched(compose_config(["train.num_seeds=3", *over]), tmp_path / "batch")
    steps = [m["env_steps"] for m in batch]
    assert len(set(steps)) == 3 and min(steps) != steps[-1], steps  # at different moments; rows shift up
    for m in batch:
        s = m["seed"]
        single = train(compose_config([f"seed={s}", *over]), tmp_path / f"single{s}")
        assert m["stop_reason"] == "max_episodes" and m["episodes"] == 150
        assert without_times(m) == without_times(single)
        np.testing.assert_array_equal(
            np.load(tmp_path / "batch" / f"seed{s}" / "losses.npy"), np.load(tmp_path / f"single{s}" / "losses.npy")
        )
        state = load_checkpoint(tmp_path / "batch" / f"seed{s}" / "checkpoint.pt")
        assert state["agent"]["learn_steps"] == m["total_training_steps"]  # frozen at its stop


def test_seed_dirs_hold_a_run_each_that_evaluate_loads(tmp_path):
    cfg = compose_config(["train.num_seeds=2", *TINY])
    metrics = train_batched(cfg, tmp_path)
    single = train(compose_config(TINY), tmp_path / "single")
    for m in metrics:
        run = tmp_path / f"seed{m['seed']}"
        assert json.loads((run / "metrics.json").read_text()) == m
        assert set(m) == set(single)
        losses = np.load(run / "losses.npy")
        assert losses.shape == (m["total_training_steps"],) == (100,)
        assert m["operation_time_s"] > 0 and m["stop_reason"] == "max_env_steps"
        state = load_checkpoint(run / "checkpoint.pt")
        assert state["format"] == CHECKPOINT_FORMAT and state["finished"] and state["config"]["seed"] == m["seed"]
        assert state["progress"]["env_steps"] == 700 and state["memory"] is None  # finished: D is not kept

        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(str(run / "tb"))
        acc.Reload()
        single_acc = EventAccumulator(str(tmp_path / "single" / "tb"))
        single_acc.Reload()
        assert set(acc.Tags()["scalars"]) == set(single_acc.Tags()["scalars"])
        assert [e.step for e in acc.Scalars("train/loss")] == [50, 100]
    assert evaluate(tmp_path / "seed1")["segments"] == 16
    assert (tmp_path / "seed1" / "route.png").is_file()
    # Started again: finished seeds are reported, not retrained; a missing seed trains alone, as before.
    assert train_batched(cfg, tmp_path) == metrics
    shutil.rmtree(tmp_path / "seed1")
    again = train_batched(cfg, tmp_path)
    assert again[0] == metrics[0] and without_times(again[1]) == without_times(metrics[1])
    (tmp_path / "seed1" / "checkpoint.pt").unlink()  # metrics.json without a finished run
    with pytest.raises(CheckpointError, match="unfinished run: batched runs are restarted, not resumed"):
        train_batched(cfg, tmp_path)


def test_a_diverging_agent_fails_alone(tmp_path):
    """Seed 0's loss stops being finite: it gets no results, seed 1 finishes, and the batch reports the failure."""
    trainer = BatchedTrainer(compose_config(["train.num_seeds=2", *TINY]), tmp_path)
    for w, _ in trainer.learner.eval_layers:
        w[0] *= 1e30  # agent 0's Q values overflow
    with pytest.raises(TrainingError, match=r"seed 0: loss became (nan|inf) at learning step 1 "):
        trainer.run()
    assert not (tmp_path / "seed0" / "metrics.json").exists()
    assert json.loads((tmp_path / "seed1" / "metrics.json").read_text())["env_steps"] == 700


@pytest.mark.slow
def test_learning_every_agent_of_a_default_batch_patrols_ring30(tmp_path):
    """The default config, K=4: every agent completes the greedy loop, each exactly when its single run does."""
    metrics = train_batched(compose_config(["train.num_seeds=4", "train.progress=false"]), tmp_path / "b")
    for m in metrics:
        assert m["eval_loop_completed"] and m["stop_reason"] == "greedy_loop_completed", m
        assert m["eval_collisions"] == 0 and m["eval_segments_reached"] == 16
        assert 0.0 < m["final_loss"] < 0.1
    fastest = min(metrics, key=lambda m: m["env_steps"])
    single = train(compose_config([f"seed={fastest['seed']}", "train.progress=false"]), tmp_path / "single")
    assert without_times(fastest) == without_times(single)
    # the first agent to stop was frozen there while the others went on
    assert len({m["total_training_steps"] for m in metrics}) == len(metrics)
    losses = np.load(Path(tmp_path / "b" / f"seed{fastest['seed']}" / "losses.npy"))
    assert losses.shape == (fastest["total_training_steps"],)
