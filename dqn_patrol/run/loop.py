"""The one training loop: Algorithm 1 for K >= 1 seeds in lockstep (a single run is K = 1).

Seed k is the single run with seed ``cfg.seed + k``: its own env, replay memory column, Eval_net, Target_net,
optimizer state and random streams, initialised as that single run initialises them. What the seeds share is
the arithmetic (one stacked learner, one vector of envs, one replay array) and the clock: every seed still
training has taken the same number of env and learning steps, so learning, the Target_net copy and the mu
schedule happen for all at the same step. A seed stops on its own budget, on a completed greedy patrol or at
``max_env_steps``; its results are written then and it leaves the batch.

The env is the paper's patrol env (its array form for K > 1) or any Gymnasium env of ``env.id``
(:mod:`dqn_patrol.env.gym_rows`: one env per seed, no mu and no loop); every ``train.eval_period`` env steps the
seeds' greedy policies are scored (:mod:`dqn_patrol.run.evaluation`).

This module is the algorithm: :class:`Training` builds the seeds (Algorithm 1's initialisation) and
``Training._loop`` is the loop. The run's files and its life round the loop (start and resume, checkpoints,
signals, stops and results, the progress bar) are :class:`~dqn_patrol.run.session.Session`'s.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dqn_patrol.config import Config, env_settings, is_patrol, settle, validate
from dqn_patrol.dqn.learner import Learner
from dqn_patrol.dqn.replay import ReplayMemory
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.env.gym_rows import EvalPool, GymRows, GymSeedEnv
from dqn_patrol.env.vector import PatrolRingVectorEnv, SingleEnvRows, env_rows
from dqn_patrol.patrol import greedy_patrol
from dqn_patrol.run.checkpoint import run_dir_lock
from dqn_patrol.run.evaluation import Score, episodes_score, patrol_score
from dqn_patrol.run.memory import check_memory
from dqn_patrol.run.record import Progress, log_learn
from dqn_patrol.run.session import DIVERGED, Session
from dqn_patrol.schedule import greedy_probability, mu_at, per_beta


def make_env(cfg: Config) -> PatrolRingEnv | GymSeedEnv:
    """Seed ``cfg.seed``'s env: the patrol env of ``env.*``, or the Gymnasium env ``env.id``."""
    return make_patrol_env(cfg) if is_patrol(cfg) else GymSeedEnv(cfg.env.id, cfg.seed)


def make_patrol_env(cfg: Config) -> PatrolRingEnv:
    return PatrolRingEnv(**env_settings(cfg), mu=settle(cfg).variant.mu, gamma=cfg.agent.gamma)  # type: ignore[arg-type]


def make_rows(envs: list[Any]) -> PatrolRingVectorEnv | SingleEnvRows | GymRows:
    """The seeds' envs as the loop's rows: the patrol env's array form, or Gymnasium envs one after another."""
    return GymRows(envs) if isinstance(envs[0], GymSeedEnv) else env_rows(envs)


def seeded_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """One independent stream per component (replay sampling, exploration, NoisyNet's noise), all from the one
    seed (a stream added later leaves the earlier ones as they were: SeedSequence's children are by index)."""
    replay_seq, explore_seq, noise_seq = np.random.SeedSequence(seed).spawn(3)
    return np.random.default_rng(replay_seq), np.random.default_rng(explore_seq), np.random.default_rng(noise_seq)


@dataclass
class Seed:
    """One seed of the batch: what is not an array row of the learner, the envs or the replay memory."""

    cfg: Config  # the single run's config (seed = this seed)
    column: int  # its replay memory column
    run_dir: Path
    env: Any  # its training env, PatrolRingEnv or GymSeedEnv (the rows hand its state back at a checkpoint or a stop)
    eval_env: PatrolRingEnv | None  # greedy patrols run here, never disturbing the training curriculum (patrol env)
    explore_rng: np.random.Generator
    progress: Progress = field(default_factory=Progress)
    writer: Any = None
    charged: float = 0.0  # wall seconds charged up to the last change of the active set
    greedy_segments: int = 0  # the most segments a greedy patrol has reached (shown by the progress bar)
    best: dict[str, torch.Tensor] | None = None  # train.keep_best: Eval_net at the best periodic evaluation


class Training(Session):
    """K runs of Algorithm 1 in lockstep; :meth:`run` trains (or resumes) them and returns each seed's metrics."""

    def __init__(self, cfg: Config, run_dir: Path) -> None:
        cfg = settle(cfg)  # a constant mu=X becomes a variant of its own (config.settle)
        validate(cfg)
        super().__init__(cfg, run_dir)  # the run dir's side (dqn_patrol.run.session)
        k = cfg.train.num_seeds
        self.patrol = is_patrol(cfg)
        self.pool = None if self.patrol else EvalPool(cfg.env.id)  # greedy episodes on a Gymnasium env
        probe = make_env(cfg)
        check_memory(cfg, probe.obs_dim, probe.n_actions)
        torch.set_num_threads(1)  # a tiny network: threads only add overhead and nondeterminism
        self.seeds: list[Seed] = []
        replay_rngs, noise_rngs = [], []
        for column in range(k):
            s = cfg.seed + column
            scfg = dataclasses.replace(cfg, seed=s)
            env, eval_env = make_env(scfg), (make_patrol_env(scfg) if self.patrol else None)
            replay_rng, explore_rng, noise_rng = seeded_generators(s)
            replay_rngs.append(replay_rng)
            noise_rngs.append(noise_rng)
            seed_dir = run_dir if k == 1 else run_dir / f"seed{s}"
            self.seeds.append(Seed(scfg, column, seed_dir, env, eval_env, explore_rng))
        self.obs_dim, self.n_actions = self.seeds[0].env.obs_dim, self.seeds[0].env.n_actions
        self.replay = ReplayMemory(k, cfg.agent, self.obs_dim, replay_rngs)  # D with capacity N, per seed
        # Eval_net's random initial weights from each seed (Algorithm 1, line 2), one stacked learner
        seeds = [cfg.seed + column for column in range(k)]
        self.learner = Learner(cfg.agent, self.obs_dim, self.n_actions, seeds, noise_rngs, cfg.device)
        self.active: list[Seed] = []  # the seeds training, in learner / env row order
        self.env_steps = 0
        self._rate_mark = (0.0, 0)  # (wall time, env steps) at the last rate point; the loop's start first
        self.envs: PatrolRingVectorEnv | SingleEnvRows | GymRows

    def seed_state(self, row: int, seed: Seed, *, finished: bool) -> dict[str, Any]:
        """Everything seed ``seed`` (at row ``row``) needs to go on; a finished one's leaves out the replay memory."""
        return {
            "agent": self.learner.agent_state(row),
            "explore_rng": seed.explore_rng.bit_generator.state,
            "replay": None if finished else self.replay.state_dict(seed.column),
            "env": self.envs.state(row),
            "progress": asdict(seed.progress),
            "best": seed.best,
        }

    def _loop(self, bar: Any, fresh: bool) -> None:
        """Algorithm 1's episodes and steps t for the seeds training, until none is left.

        The inner loop is one step t for every seed. It pauses where a seed stops, every ``checkpoint_every``
        steps, where a timed checkpoint is due or a signal came: the run's side (:meth:`Session._pause`) writes
        the seeds that stopped and the checkpoint, and the seeds left go on."""
        cfg = self.cfg
        a, t = cfg.agent, cfg.train
        if t.max_episodes <= 0:
            self.envs = make_rows([s.env for s in self.active])
            self._stop(dict.fromkeys(range(len(self.active)), "max_episodes"))
            return
        if fresh:
            for seed in self.active:
                seed.env.reset()  # s_1: the first segment's start (Algorithm 1's first episode; section 3.2)
        envs = self.envs = make_rows([s.env for s in self.active])
        envs.mu = mu = mu_at(self.learner.learn_steps, cfg.variant.mu, cfg.variant.mu_switch_step)
        obs = envs.observe()
        returns = np.array([s.progress.episode_return for s in self.active])  # each seed's episode return so far
        self._start_clock(fresh)
        self._rate_mark = (time.perf_counter(), self.env_steps)
        while self.active:
            seeds = self.active
            cols = np.array([s.column for s in seeds])
            rngs = [s.explore_rng for s in seeds]
            stops: dict[int, str] = {}  # batch row -> stop reason
            while not stops:
                if t.max_env_steps is not None and self.env_steps >= t.max_env_steps:
                    stops = dict.fromkeys(range(len(seeds)), "max_env_steps")
                    break
                # ---- Algorithm 1, one step t, for every seed ---------------------------------------------
                # "With probability epsilon select a random action a_t, otherwise a_t = argmax_a Q(s_t, a; theta)"
                # (Table 1's 0.9 is the greedy probability: docs/reproduction.md, Epsilon; or SB3's linear schedule
                # with agent.exploration_fraction), each seed with its own generator: a random action, or -1 for
                # the argmax, computed only when some seed acts greedily.
                eps = greedy_probability(
                    self.env_steps,
                    a.epsilon_greedy,
                    a.exploration_fraction,
                    a.exploration_initial_eps,
                    a.exploration_final_eps,
                    t.max_env_steps,
                )
                explore = [-1 if rng.random() < eps else int(rng.integers(self.n_actions)) for rng in rngs]
                if -1 in explore:
                    greedy = self.learner.greedy(obs).tolist()
                    explore = [g if e < 0 else e for g, e in zip(greedy, explore, strict=True)]
                actions = np.array(explore)
                # Execute a_t, observe r_t (eq. 7) and s_{t+1}; store the transition (s_t, a_t, r_t, s_{t+1}) in D.
                next_obs, rewards, terminated, truncated, loop_done = envs.step(actions)
                self.replay.add(cols, obs, actions, rewards, next_obs, terminated, truncated)
                self.env_steps += 1
                returns += rewards
                if a.target_update_env_steps and self.env_steps % a.target_update_env_steps == 0:
                    self.learner.sync_target()  # Target_net <- Eval_net by env steps, as SB3 counts them
                # Every learn_every steps after learn_start (the tutorial code's), gradient_steps times: sample a
                # random minibatch from D for each seed, set y_j (eq. 4), a gradient descent step on L (eqs. 5,
                # 6); Target_net's copy every C learning steps is the learner's. Then PER's priorities and mu's
                # schedule (changeable mu, section 4.3).
                if self.env_steps > a.learn_start and self.env_steps % a.learn_every == 0:
                    for _ in range(a.gradient_steps):
                        beta = per_beta(self.learner.learn_steps, a.per_beta0, a.per_beta_steps)
                        sample = self.replay.sample(cols, a.batch_size, beta)
                        result = self.learner.learn(sample.batch, sample.weights)
                        if a.prioritized:
                            self.replay.update_priorities(cols, sample.slots, result.td_errors)
                        losses = result.losses
                        if not np.isfinite(losses).all():
                            stops.update(dict.fromkeys(np.flatnonzero(~np.isfinite(losses)).tolist(), DIVERGED))
                        steps = self.learner.learn_steps
                        rate = self._rate() if steps % t.log_stats_every == 0 else None
                        new_mu = mu_at(steps, cfg.variant.mu, cfg.variant.mu_switch_step)
                        if new_mu != mu:
                            mu = envs.mu = new_mu
                        segments = envs.segment.tolist() if self.patrol else [None] * len(seeds)
                        q_taken = result.q_taken.tolist()
                        for seed, loss, segment, q in zip(seeds, losses.tolist(), segments, q_taken, strict=True):
                            seed.progress.losses.append(loss)
                            log_learn(
                                seed.writer, seed.progress, loss, steps, cfg, mu, segment, eps, self.env_steps, q, rate
                            )
                obs = next_obs  # s_t <- s_{t+1}
                # The seeds whose episode ended at this step (a terminal or the step cap): the greedy check
                # (docs/reproduction.md, Stopping) and a stop, or the next episode's s_1.
                resets = []
                for j in envs.ended:
                    if j in stops:
                        continue
                    p = seeds[j].progress
                    p.env_steps, p.episode_return = self.env_steps, float(returns[j])
                    p.episode_length = envs.episode_steps(j)
                    p.end_episode(bool(loop_done[j]), self.learner.learn_steps)
                    check = self.patrol and (loop_done[j] or p.episode % t.eval_every == 0)
                    if check and self.learner.learn_steps > 0 and self._greedy_check(j) and t.stop_on_loop:
                        stops[j] = "greedy_loop_completed"
                    elif p.episode >= t.max_episodes:
                        stops[j] = "max_episodes"
                    else:
                        resets.append(j)
                        returns[j] = 0.0
                if resets:
                    obs[resets] = envs.reset(resets)
                if t.eval_period and self.env_steps % t.eval_period == 0:
                    self._evaluate()  # the greedy policies' scores (not Algorithm 1: the run's measurements)
                # -------------------------------------------------------------------------------------------
                if self.env_steps % 100 == 0 and self._tick(bar):  # the progress bar; a timed checkpoint due
                    break
                if self.interrupted is not None or (t.checkpoint_every and self.env_steps % t.checkpoint_every == 0):
                    break
            for j, seed in enumerate(seeds):  # the counters kept in arrays, for a stop or a checkpoint
                p = seed.progress
                p.env_steps, p.episode_return, p.episode_length = (
                    self.env_steps,
                    float(returns[j]),
                    envs.episode_steps(j),
                )
            keep = [j for j in range(len(seeds)) if j not in stops]
            obs, returns = obs[keep], returns[keep]
            self._pause(stops)  # write the seeds that stopped; a checkpoint; an interruption

    def _rate(self) -> float:
        """Env steps per wall second since the last call, or since this process's loop began (each seed's own
        steps: a batch of K takes K times as many), for TensorBoard's train/env_steps_per_s."""
        now, (then, steps) = time.perf_counter(), self._rate_mark
        self._rate_mark = (now, self.env_steps)
        return (self.env_steps - steps) / max(now - then, 1e-9)

    def score(self, row: int) -> Score:
        """The greedy policy of batch row ``row`` now: one patrol, or ``train.eval_episodes`` episodes."""
        if self.pool is None:
            return patrol_score(self.active[row].eval_env, self.learner.policy(row))
        return episodes_score(self.pool, self.learner.act(row), self.cfg.train.eval_episodes)

    def _evaluate(self) -> None:
        """Every ``train.eval_period`` env steps: each seed's greedy score to TensorBoard; the best kept."""
        for row, seed in enumerate(self.active):
            score = self.score(row)
            for tag, value in score.scalars.items():
                seed.writer.add_scalar(tag, value, self.env_steps)
            p = seed.progress
            if p.best_eval_score is None or score.value > p.best_eval_score:
                p.best_eval_score, p.best_eval_env_step = score.value, self.env_steps
                if self.cfg.train.keep_best:
                    seed.best = self.learner.weights(row)

    def _greedy_check(self, row: int) -> bool:
        seed = self.active[row]
        p = seed.progress
        if p.first_greedy_loop_learn_step is not None:
            return True
        assert seed.eval_env is not None  # the patrol env's check
        result = greedy_patrol(seed.eval_env, self.learner.policy(row))
        seed.greedy_segments = max(seed.greedy_segments, result.segments_reached)
        if result.completed:
            p.first_greedy_loop_learn_step = self.learner.learn_steps
            p.first_greedy_loop_env_step = p.env_steps
            p.first_greedy_loop_time_s = self._charge(seed, time.perf_counter())
        return result.completed


def train(cfg: Config, run_dir: Path) -> list[dict[str, Any]]:
    """Train (or resume) the ``train.num_seeds`` seeds of ``cfg`` in ``run_dir``; each seed's metrics, in order.

    One process at a time writes a run dir: a second one is refused (:class:`RunDirBusy`) and changes nothing.
    """
    with run_dir_lock(run_dir):
        return Training(cfg, run_dir).run()
