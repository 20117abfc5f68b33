"""A run's files and its life round the loop: start or resume, checkpoints, signals, stops and results.

:class:`Session` is the part of :class:`~dqn_patrol.run.loop.Training` that is not Algorithm 1: the loop
(``Training._loop``) calls it where a run starts its clock, every 100 env steps (the progress bar, a timed
checkpoint) and where it pauses (seeds that stopped, a checkpoint, a signal).

Files. A single run writes into its run dir; a batch writes seed s into ``run_dir/seed{s}``: ``metrics.json``,
``losses.npy``, TensorBoard's event files and a finished ``checkpoint.pt``. ``train.checkpoint_every=N`` saves the
whole batch (every seed still training) into ``run_dir/checkpoint.pt`` every N env steps; the same command on the
same run dir resumes it exactly, reporting the seeds that finished; ``train.checkpoint_every_s`` (default 60) saves
by wall time, and SIGINT / SIGTERM save at the next env step and stop (:class:`Interrupted`).

Times. While n seeds train, each is charged 1/n of every wall second; its ``operation_time_s`` is its charge.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from threadpoolctl import threadpool_limits

from dqn_patrol.config import Config
from dqn_patrol.dqn.learner import Learner, flush_denormals
from dqn_patrol.dqn.replay import ReplayMemory
from dqn_patrol.env.gym_rows import EvalPool, GymRows
from dqn_patrol.env.vector import PatrolRingVectorEnv, SingleEnvRows
from dqn_patrol.patrol import PatrolResult, greedy_patrol
from dqn_patrol.run.checkpoint import CheckpointError, save_checkpoint, write_json
from dqn_patrol.run.evaluation import final_scores
from dqn_patrol.run.record import (
    EVENTS,
    LOSSES,
    METRICS,
    BurstWriter,
    Progress,
    best_metrics,
    compact_events,
    events_dir,
    gym_metrics,
    metrics,
    results_match,
    write_results,
)
from dqn_patrol.run.resume import CHECKPOINT, CHECKPOINT_FORMAT, config_dict, identity, read_checkpoint

if TYPE_CHECKING:
    from dqn_patrol.run.loop import Seed

log = logging.getLogger(__name__)  # the CLI writes it to stderr and train.log
SAVE_COST_FACTOR = 50  # a timed checkpoint waits at least this many times the last save's duration (<= 2%)
DIVERGED = "loss_not_finite"  # a stop that writes no results and fails the run at its end
FAILED = "failed.json"  # a diverged seed's reason, for the sweep's aggregation


class TrainingError(RuntimeError):
    """A fault during training (a loss that is no longer finite)."""


SAME_REQUEST_S = 1.0  # a repeat of the signal within this many seconds is the same request (Slurm sends two)


class Interrupted(Exception):
    """SIGINT or SIGTERM stopped the run after its state was saved: the same command continues it exactly."""

    def __init__(self, signum: int, run_dir: Path, env_steps: int) -> None:
        self.signum, self.run_dir, self.env_steps = signum, run_dir, env_steps
        name = signal.Signals(signum).name
        super().__init__(
            f"interrupted ({name}) at env step {env_steps}: saved in {run_dir / CHECKPOINT}; "
            "run the same command to continue"
        )

    def __reduce__(self) -> tuple[Any, ...]:  # picklable: it crosses process pools (make study)
        return (Interrupted, (self.signum, self.run_dir, self.env_steps))


class Session:
    """The run dir's side of a :class:`~dqn_patrol.run.loop.Training`; :meth:`run` trains (or resumes) it."""

    # Set by Training: the seeds, and the learner, replay memory and env rows they share.
    seeds: list[Seed]
    active: list[Seed]  # the seeds training, in learner / env row order
    learner: Learner
    replay: ReplayMemory
    envs: PatrolRingVectorEnv | SingleEnvRows | GymRows
    env_steps: int
    obs_dim: int
    pool: EvalPool | None  # None on the patrol env

    def __init__(self, cfg: Config, run_dir: Path) -> None:
        self.cfg, self.run_dir = cfg, run_dir
        # What the run is trained on (the map file's contents, the code), read once: every checkpoint records this.
        self.identity = identity(cfg)
        self.results: dict[int, dict[str, Any]] = {}
        self.failures: list[str] = []
        self.phase_start = 0.0
        self.interrupted: int | None = None  # the signal that asked the run to save and stop
        self.saved_at = 0.0  # perf_counter of the last checkpoint (train.checkpoint_every_s)
        self.save_s = 0.0  # how long it took

    # Training's: what a seed's checkpoint holds, and the loop.
    def seed_state(self, row: int, seed: Seed, *, finished: bool) -> dict[str, Any]:
        raise NotImplementedError

    def _loop(self, bar: Any, fresh: bool) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------------------------ start and resume

    def _start(self) -> dict[int, dict[str, Any]]:
        """Report finished seeds, restore the batch checkpoint if there is one; returns the states restored."""
        ckpt = self.run_dir / CHECKPOINT
        batch: dict[str, Any] | None = None
        for seed in self.seeds:
            path = seed.run_dir / CHECKPOINT
            if path.exists():
                state = read_checkpoint(path, seed.cfg, seed.run_dir)
                if state.get("finished"):
                    self._report_finished(seed, state)
                elif path == ckpt:
                    batch = state
                else:
                    raise CheckpointError(f"{path} is not a finished run: delete {seed.run_dir} to train it again")
            elif (seed.run_dir / METRICS).exists():
                raise CheckpointError(f"{seed.run_dir} holds {METRICS} but no {CHECKPOINT}: refusing to train over it")
        if batch is None and len(self.seeds) > 1 and ckpt.exists():
            state = read_checkpoint(ckpt, self.cfg, self.run_dir)
            batch = None if state.get("finished") else state
        restored: dict[int, dict[str, Any]] = {}
        if batch is not None:
            self.env_steps = int(batch["env_steps"])
            for seed in self.seeds:
                if seed.cfg.seed in self.results:
                    continue
                if str(seed.cfg.seed) not in batch["seeds"]:
                    raise CheckpointError(f"checkpoint {ckpt} does not hold seed {seed.cfg.seed}; use a new run dir")
                restored[seed.cfg.seed] = batch["seeds"][str(seed.cfg.seed)]
        return restored

    def _report_finished(self, seed: Seed, state: dict[str, Any]) -> None:
        log.warning(f"run already finished: {seed.run_dir} (delete {CHECKPOINT} to train again)")
        try:
            result: dict[str, Any] = dict(state["metrics"])
            losses = list(state["seeds"][str(seed.cfg.seed)]["progress"]["losses"])
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(
                f"checkpoint {seed.run_dir / CHECKPOINT} does not hold a finished run's results ({err!r})"
            ) from None
        if not results_match(seed.run_dir, losses, result):
            if (seed.run_dir / METRICS).exists() or (seed.run_dir / LOSSES).exists():
                log.warning(f"{seed.run_dir}: {METRICS} or {LOSSES} differ from the checkpoint; rewritten")
            write_results(seed.run_dir, losses, result)
        self.results[seed.cfg.seed] = result

    def _restore(self, row: int, seed: Seed, state: dict[str, Any]) -> None:
        try:
            self.learner.load_agent_state(row, state["agent"])
            seed.explore_rng.bit_generator.state = state["explore_rng"]
            self.replay.load_state_dict(seed.column, state["replay"])
            seed.env.load_state_dict(state["env"])
            seed.progress = Progress(**state["progress"])
            seed.best = state["best"]
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise CheckpointError(
                f"checkpoint {self.run_dir / CHECKPOINT} does not hold a complete training state ({err})"
            ) from None
        seed.charged = seed.progress.elapsed_s

    def save(self) -> None:
        """The whole batch, every seed still training, at this env step (atomic)."""
        now = time.perf_counter()
        for seed in self.active:
            seed.progress.elapsed_s = self._charge(seed, now)
        state = {
            "format": CHECKPOINT_FORMAT,
            "config": config_dict(self.cfg),
            "identity": self.identity,
            "finished": False,
            "env_steps": self.env_steps,
            "seeds": {str(s.cfg.seed): self.seed_state(j, s, finished=False) for j, s in enumerate(self.active)},
        }
        for seed in self.active:
            seed.writer.flush()  # every point up to the checkpoint is on disk: a resumed run re-logs only later ones
        save_checkpoint(self.run_dir / CHECKPOINT, state)
        self.saved_at = time.perf_counter()
        self.save_s = self.saved_at - now

    # ------------------------------------------------------------------------------------------ the run

    def run(self) -> list[dict[str, Any]]:
        from torch.utils.tensorboard import SummaryWriter  # deferred: it costs a second to import

        restored = self._start()
        self.active = [s for s in self.seeds if s.cfg.seed not in self.results]
        if not self.active:
            if len(self.seeds) > 1:  # killed after its last seed finished, before the batch's file was removed
                (self.run_dir / CHECKPOINT).unlink(missing_ok=True)
            return [self.results[s.cfg.seed] for s in self.seeds]
        self.learner.keep([s.column for s in self.active])
        for row, seed in enumerate(self.active):
            seed.run_dir.mkdir(parents=True, exist_ok=True)
            tb = events_dir(seed.run_dir)
            purge: int | None = None
            if seed.cfg.seed in restored:
                self._restore(row, seed, restored[seed.cfg.seed])
                purge = self.env_steps + 1  # drop what a killed run logged after its last checkpoint (x = env step)
            elif any(tb.glob(EVENTS)):
                log.warning(
                    f"{seed.run_dir}: an earlier run left no checkpoint; starting again from scratch "
                    "(its TensorBoard curves are hidden)"
                )
                purge = 0
            if purge is not None:
                compact_events(tb, purge)
            seed.writer = BurstWriter(SummaryWriter(str(tb)))
        if restored:
            log.warning(f"resuming {self.run_dir} at env step {self.env_steps}")
        bar = self._progress_bar()
        handlers = self._catch_signals()
        try:  # a diverging network overflows: its loss reports it with the learning step
            with flush_denormals(), np.errstate(over="ignore", invalid="ignore"), threadpool_limits(1):
                self._loop(bar, fresh=not restored)
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
            for seed in self.active:
                seed.writer.close()
            if bar is not None:
                bar.close()
        if self.failures:
            t = self.cfg.train
            kept = (
                f", the last checkpoint in {self.run_dir} is kept" if t.checkpoint_every or t.checkpoint_every_s else ""
            )
            if len(self.seeds) == 1:
                raise TrainingError(f"{self.failures[0]}; stopped{kept} (try a smaller agent.lr)")
            others = f"the other seeds are in {self.run_dir}" if len(self.failures) < len(self.seeds) else "none left"
            raise TrainingError(
                "; ".join(self.failures) + f" (no results for it; {others}; train it again in a new run dir)"
            )
        if len(self.seeds) > 1 and (self.run_dir / CHECKPOINT).exists():
            (self.run_dir / CHECKPOINT).unlink()  # every seed is in its own dir now
        return [self.results[s.cfg.seed] for s in self.seeds]

    # ------------------------------------------------------------------------------ what the loop calls

    def _start_clock(self, fresh: bool) -> None:
        """Before the first step: a fresh run's first checkpoint, then the clock the seeds are charged by."""
        t = self.cfg.train
        self.phase_start = time.perf_counter()
        if (t.checkpoint_every or t.checkpoint_every_s) and fresh:
            self.save()  # a run killed before its first checkpoint can then resume too
        # The clock starts after that save, which no run is charged for: its first call in a process imports
        # torch.optim (about a second), which the finished run's checkpoint would pay anyway.
        self.phase_start = self.saved_at = time.perf_counter()

    def _tick(self, bar: Any) -> bool:
        """Every 100 env steps: the progress bar; whether a timed checkpoint is due (the loop pauses for it)."""
        if bar is not None:
            self._show(bar)
        return self._save_due()

    def _pause(self, stops: dict[int, str]) -> None:
        """The loop paused: write the seeds at batch rows ``stops`` and drop them; save where a checkpoint is due;
        raise :class:`Interrupted` (after saving) where a signal asked the run to stop."""
        t = self.cfg.train
        if stops:
            self._stop(stops)
        if self.active and self.interrupted is not None:
            self.save()
            raise Interrupted(self.interrupted, self.run_dir, self.env_steps)
        if self.active and (self._save_due() or (t.checkpoint_every and self.env_steps % t.checkpoint_every == 0)):
            self.save()

    def _save_due(self) -> bool:
        """A timed checkpoint is due: ``train.checkpoint_every_s`` since the last, and at least 50 times as long
        as that save took, so that saving costs a run at most 2% (a batch of 32 memories takes seconds to write)."""
        every = self.cfg.train.checkpoint_every_s
        if not every:
            return False
        return time.perf_counter() - self.saved_at >= max(every, SAVE_COST_FACTOR * self.save_s)

    def _catch_signals(self) -> dict[int, Any]:
        """SIGINT and SIGTERM ask the loop to save at the next env step and stop; a second one stops at once.

        The same signal again within ``SAME_REQUEST_S`` is the same request: at a job's time limit Slurm sends
        SIGTERM to the job step and to the job, a few ms apart, and the run should still save."""
        if threading.current_thread() is not threading.main_thread():
            return {}  # signals reach the main thread only
        first = [0.0]

        def ask(signum: int, frame: Any) -> None:
            if self.interrupted is not None:
                if signum == self.interrupted and time.monotonic() - first[0] < SAME_REQUEST_S:
                    return
                raise KeyboardInterrupt  # asked twice: stop without saving
            first[0] = time.monotonic()  # before self.interrupted: the next signal compares with it
            self.interrupted = signum

        return {signum: signal.signal(signum, ask) for signum in (signal.SIGINT, signal.SIGTERM)}

    def _charge(self, seed: Seed, now: float) -> float:
        return seed.charged + (now - self.phase_start) / len(self.active)

    def _stop(self, stops: dict[int, str]) -> None:
        """Write the seeds at batch rows ``stops`` as they are now, then drop them from the batch."""
        now = time.perf_counter()
        for seed in self.active:
            seed.charged = self._charge(seed, now)
        self.phase_start = now
        for j, reason in stops.items():
            seed = self.active[j]
            p = seed.progress
            if reason == DIVERGED:
                who = "" if len(self.seeds) == 1 else f"seed {seed.cfg.seed}: "
                why = f"loss became {p.losses[-1]} at learning step {self.learner.learn_steps}"
                self.failures.append(who + why)
                seed.run_dir.mkdir(parents=True, exist_ok=True)
                write_json(seed.run_dir / FAILED, {"reason": f"diverged: {why}", "seed": seed.cfg.seed})
                seed.writer.close()
                continue
            p.stop_reason, p.elapsed_s = reason, seed.charged
            self.envs.write_state(j, seed.env)  # the env as the single run leaves it
            result = self._results(j, seed)
            # Order matters for a kill at any moment: the checkpoint marked finished (holding the metrics) first,
            # then the loss curve and metrics.json, each atomic; a rerun rewrites whichever is missing.
            state = {
                "format": CHECKPOINT_FORMAT,
                "config": config_dict(seed.cfg),
                "identity": self.identity,
                "finished": True,
                "metrics": result,
                "seeds": {str(seed.cfg.seed): self.seed_state(j, seed, finished=True)},
            }
            seed.writer.flush()  # every TensorBoard point on disk first: a kill after the next line loses none
            save_checkpoint(seed.run_dir / CHECKPOINT, state)
            write_results(seed.run_dir, p.losses, result)
            (seed.run_dir / FAILED).unlink(missing_ok=True)  # an earlier attempt's divergence, now trained again
            seed.writer.close()
            self.results[seed.cfg.seed] = result
        keep = [j for j in range(len(self.active)) if j not in stops]
        if keep:
            self.learner.keep(keep)
            self.envs.keep(keep)
        self.active = [self.active[j] for j in keep]

    def _with_best(self, row: int, seed: Seed, score: Any) -> Any:
        """``score(row)`` on the best evaluated weights (train.keep_best), the final ones put back after."""
        if seed.best is None:
            return None
        final = self.learner.weights(row)
        self.learner.set_weights(row, seed.best)
        try:
            return score(row)
        finally:
            self.learner.set_weights(row, final)

    def _results(self, row: int, seed: Seed) -> dict[str, Any]:
        """``metrics.json`` of the seed at batch row ``row``: its final greedy patrol (patrol env), or its final and
        best weights scored on train.score_episodes greedy episodes (a Gymnasium env)."""
        p, steps = seed.progress, self.learner.learn_steps
        if self.pool is not None:
            pool, n = self.pool, self.cfg.train.score_episodes

            def score(r: int) -> dict[str, Any]:
                return final_scores(pool, self.learner.act(r), n)

            scores = {"final": score(row)}
            best = self._with_best(row, seed, score)
            if best is not None:
                scores["best"] = best
            return gym_metrics(seed.cfg, p, steps, scores, self.obs_dim)
        assert seed.eval_env is not None
        eval_env = seed.eval_env

        def patrol(r: int) -> PatrolResult:
            return greedy_patrol(eval_env, self.learner.policy(r))

        result = metrics(seed.cfg, p, steps, patrol(row), self.obs_dim, seed.env.num_segments)
        if self.cfg.train.eval_period:
            result |= best_metrics(p, self._with_best(row, seed, patrol))
        return result

    def _progress_bar(self) -> Any:
        if not self.cfg.train.progress:
            return None
        from tqdm import tqdm

        k = len(self.active)
        desc = "train" if k == 1 else f"train x{k}"
        # The bar counts env steps against max_env_steps where it is set. A run that stops at its first greedy
        # loop has no known end: the bar then shows the count and the rate, and how far the greedy patrol gets.
        return tqdm(total=self.cfg.train.max_env_steps, initial=self.env_steps, unit="step", desc=desc)

    def _show(self, bar: Any) -> None:
        bar.update(self.env_steps - bar.n)  # to the env step itself: a resumed run starts between two shows
        if self.env_steps % 1000:
            return
        done = len(self.seeds) - len(self.active)
        finished = f"seeds done {done}/{len(self.seeds)}, " if len(self.seeds) > 1 else ""
        episode = max(s.progress.episode for s in self.active)
        if self.pool is None:
            segments = self.seeds[0].env.num_segments
            best = max(s.greedy_segments for s in self.active)
            bar.set_postfix_str(f"{finished}episode {episode}, greedy patrol best {best}/{segments} segments")
            return
        scores = [s.progress.best_eval_score for s in self.active if s.progress.best_eval_score is not None]
        evaluated = f", eval best {max(scores):.4g}" if scores else ""
        bar.set_postfix_str(f"{finished}episode {episode}{evaluated}")
