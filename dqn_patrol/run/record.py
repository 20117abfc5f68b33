"""What a run records: its counters (``Progress``), TensorBoard curves, and ``metrics.json`` / ``losses.npy``."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.config import Config
from dqn_patrol.convergence import convergence_step, loss_at_convergence
from dqn_patrol.dqn.replay import ReplayMemory
from dqn_patrol.patrol import PatrolResult
from dqn_patrol.run.checkpoint import write_json, write_npy

METRICS = "metrics.json"
LOSSES = "losses.npy"
EVENTS = "events.out.tfevents.*"
LEGACY_EVENTS_DIR = "tb"


def events_dir(run_dir: Path) -> Path:
    """Where a run's TensorBoard event files lie: the run dir itself, so that TensorBoard names the run by its dir;
    ``tb/`` below it for a run started by an earlier version, which keeps writing there when resumed."""
    legacy = run_dir / LEGACY_EVENTS_DIR
    return legacy if legacy.is_dir() else run_dir


FINAL_LOSS_WINDOW = 100  # learning steps averaged for final_loss (Table 2's "loss function")


def empty_window() -> dict[str, float]:
    """Sums over one TensorBoard logging window: loss and its count, episode returns, lengths and count."""
    return {"loss": 0.0, "n": 0, "ret": 0.0, "len": 0, "eps": 0, "q": 0.0}


@dataclass
class Progress:
    """One seed's counters and records: all of it goes into the checkpoint."""

    episode: int = 0
    env_steps: int = 0
    episode_return: float = 0.0
    episode_length: int = 0
    exploring_loops: int = 0  # times the epsilon-greedy training run got round the loop (not the success measure)
    first_exploring_loop_learn_step: int | None = None
    first_greedy_loop_learn_step: int | None = None
    first_greedy_loop_env_step: int | None = None
    first_greedy_loop_time_s: float | None = None
    best_eval_score: float | None = None  # the best periodic greedy evaluation (train.eval_period) so far
    best_eval_env_step: int | None = None  # and the env step it was made at
    elapsed_s: float = 0.0  # wall seconds charged to this seed over every resumption
    stop_reason: str = ""
    losses: list[float] = field(default_factory=list)
    window: dict[str, float] = field(default_factory=empty_window)

    def end_episode(self, loop_completed: bool, learn_steps: int) -> None:
        p, w = self, self.window
        p.episode += 1
        w["ret"] += p.episode_return
        w["len"] += p.episode_length
        w["eps"] += 1
        if loop_completed:
            p.exploring_loops += 1
            if p.first_exploring_loop_learn_step is None:
                p.first_exploring_loop_learn_step = learn_steps


class BurstWriter:
    """A TensorBoard ``SummaryWriter`` that takes scalars in bursts of ``BURST`` points.

    The writer's thread wakes for every point it is handed and then competes with the training loop for the
    interpreter; handing it the points in bursts wakes it once a burst, for the same points in the same order
    (make bench measures both). ``flush`` and ``close`` hand over what is held first, so a checkpoint still has
    every point up to it on disk.
    """

    BURST = 64

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.held: list[tuple[str, float, int]] = []

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.held.append((tag, value, step))
        if len(self.held) >= self.BURST:
            self._hand_over()

    def _hand_over(self) -> None:
        for tag, value, step in self.held:
            self.writer.add_scalar(tag, value, step)
        self.held.clear()

    def flush(self) -> None:
        self._hand_over()
        self.writer.flush()

    def close(self) -> None:
        self._hand_over()
        self.writer.close()


def log_learn(
    writer: Any,
    p: Progress,
    loss: float,
    step: int,
    cfg: Config,
    mu: float,
    segment: int | None,
    greedy: float,
    x: int,
    q_taken: float = 0.0,
    steps_per_s: float | None = None,
) -> None:
    """TensorBoard at x = the env step (``x``): the mean loss every ``train.log_every`` learning steps (``step``),
    the episodes' means and the schedule every ``train.log_stats_every`` (mu and the segment on the patrol env,
    ``segment`` None elsewhere), the mean Q of the sampled actions beside the loss, and the env steps per
    wall second (``steps_per_s``) where the loop has a figure."""
    w, t = p.window, cfg.train
    w["loss"] += loss
    w["q"] += q_taken
    w["n"] += 1
    if step % t.log_every == 0:
        writer.add_scalar("train/loss", w["loss"] / w["n"], x)
        writer.add_scalar("train/q_mean", w["q"] / w["n"], x)
        w["loss"], w["n"], w["q"] = 0.0, 0, 0.0
    if step % t.log_stats_every == 0:
        if w["eps"]:
            writer.add_scalar("train/episode_reward", w["ret"] / w["eps"], x)
            writer.add_scalar("train/episode_length", w["len"] / w["eps"], x)
        writer.add_scalar("train/epsilon_random", 1.0 - greedy, x)  # greedy: P(greedy action) now
        if segment is not None:
            writer.add_scalar("train/mu", mu, x)
            writer.add_scalar("train/segment", segment, x)
        writer.add_scalar("train/episode", p.episode, x)
        writer.add_scalar("train/learning_steps", step, x)
        if steps_per_s is not None:
            writer.add_scalar("train/env_steps_per_s", steps_per_s, x)
        w["ret"], w["len"], w["eps"] = 0.0, 0, 0


def final_loss(p: Progress) -> float | None:
    """Table 2's "loss function": the mean loss of the last FINAL_LOSS_WINDOW learning steps (None before any)."""
    window = p.losses[-FINAL_LOSS_WINDOW:]
    return float(np.mean(window)) if window else None


def metrics(
    cfg: Config, p: Progress, learn_steps: int, final: PatrolResult, obs_dim: int, segments: int
) -> dict[str, Any]:
    """``metrics.json`` of a seed (``cfg.seed``) whose final greedy patrol is ``final``; docs/outputs.md has each field.

    ``segments`` is the env's: a map with N waypoints has N + 1 (the last back to S), whatever ``env.segments`` says.
    """
    losses = np.asarray(p.losses)
    converged = convergence_step(losses)  # Table 2's "convergence steps", read off the loss curve
    return {
        "seed": cfg.seed,
        "variant": cfg.variant.name,
        "mu": cfg.variant.mu,
        "mu_switch_step": cfg.variant.mu_switch_step,
        "map": cfg.env.map,
        "segments": segments,
        "observation": cfg.env.observation,
        "operation_time_s": round(p.elapsed_s, 3),
        "total_training_steps": learn_steps,
        "final_loss": final_loss(p),
        "convergence_step": converged,
        "loss_at_convergence": loss_at_convergence(losses, converged),
        "exploring_loops": p.exploring_loops,
        "greedy_loop_completed": final.completed,
        "greedy_path_length": final.steps,
        "greedy_collisions": final.collisions,
        "greedy_segments_reached": final.segments_reached,
        "greedy_end": final.reason,
        "env_steps": p.env_steps,
        "episodes": p.episode,
        "first_exploring_loop_learn_step": p.first_exploring_loop_learn_step,
        "first_greedy_loop_learn_step": p.first_greedy_loop_learn_step,
        "first_greedy_loop_env_step": p.first_greedy_loop_env_step,
        "first_greedy_loop_time_s": p.first_greedy_loop_time_s,
        "stop_reason": p.stop_reason,
        "replay_bytes_per_transition": ReplayMemory.bytes_per_transition(obs_dim),
    }


def best_metrics(p: Progress, best: PatrolResult | None) -> dict[str, Any]:
    """The patrol env's periodic evaluations in ``metrics.json`` (with train.eval_period): the best greedy patrol's
    env step, and with train.keep_best that patrol's result."""
    out: dict[str, Any] = {"best_eval_env_step": p.best_eval_env_step}
    if best is not None:
        out |= {"best_greedy_loop_completed": best.completed, "best_greedy_segments_reached": best.segments_reached}
    return out


def gym_metrics(
    cfg: Config, p: Progress, learn_steps: int, scores: dict[str, dict[str, Any]], obs_dim: int
) -> dict[str, Any]:
    """``metrics.json`` of a seed trained on a Gymnasium env: the final weights' score and the best evaluated
    weights' (``scores``: their mean and standard deviation over train.score_episodes greedy episodes)."""
    final, best = scores["final"], scores.get("best")
    return {
        "seed": cfg.seed,
        "env_id": cfg.env.id,
        "algo": cfg.algo,
        "operation_time_s": round(p.elapsed_s, 3),
        "total_training_steps": learn_steps,
        "final_loss": final_loss(p),
        "env_steps": p.env_steps,
        "episodes": p.episode,
        "score_episodes": final["episodes"],
        "final_score": final["mean"],
        "final_score_std": final["std"],
        "best_eval_score": p.best_eval_score,
        "best_eval_env_step": p.best_eval_env_step,
        "best_score": best["mean"] if best else None,
        "best_score_std": best["std"] if best else None,
        "stop_reason": p.stop_reason,
        "replay_bytes_per_transition": ReplayMemory.bytes_per_transition(obs_dim),
    }


def compact_events(tb_dir: Path, before_step: int) -> None:
    """Rewrite ``tb_dir``'s event files keeping the scalars logged before ``before_step`` only, once each.

    A run resumed from a checkpoint logs again what its killed predecessor logged after that checkpoint;
    TensorBoard's own purge hides those points only when TensorBoard reads the files, so other readers would see
    each step twice. The kept points go into a new file before the old ones are removed, and points are kept
    once per (tag, step): a kill in between leaves duplicates that the next compaction removes.
    """
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from torch.utils.tensorboard import SummaryWriter

    files = sorted(tb_dir.glob(EVENTS))
    if not files:
        return
    kept: dict[tuple[str, int], tuple[float, float]] = {}
    for path in files:
        for event in EventFileLoader(str(path)).Load():
            for v in event.summary.value:
                if event.step < before_step:
                    value = v.tensor.float_val[0] if v.HasField("tensor") else v.simple_value
                    kept[(v.tag, event.step)] = (float(value), event.wall_time)
    writer = SummaryWriter(str(tb_dir), filename_suffix=".compacted")
    for (tag, step), (value, wall_time) in sorted(kept.items(), key=lambda item: (item[0][1], item[0][0])):
        writer.add_scalar(tag, value, step, walltime=wall_time)
    writer.close()
    for path in files:
        path.unlink()


def results_match(run_dir: Path, losses: list[float], result: dict[str, Any]) -> bool:
    """Whether ``run_dir``'s ``metrics.json`` and ``losses.npy`` hold exactly ``result`` and ``losses``."""
    try:
        on_disk = json.loads((run_dir / METRICS).read_text())
        curve = np.load(run_dir / LOSSES, allow_pickle=False)
    except (OSError, ValueError):  # missing, truncated or not JSON / .npy
        return False
    expected = json.loads(json.dumps(result, sort_keys=True))  # as write_json stores it
    return on_disk == expected and np.array_equal(curve, np.asarray(losses, dtype=np.float32))


def write_results(run_dir: Path, losses: list[float], result: dict[str, Any]) -> None:
    """``losses.npy`` then ``metrics.json``, each atomic."""
    write_npy(run_dir / LOSSES, np.asarray(losses, dtype=np.float32))
    write_json(run_dir / METRICS, result)
