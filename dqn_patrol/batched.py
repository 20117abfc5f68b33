"""``train.num_seeds=K``: K independent runs of Algorithm 1 trained in lockstep in one process.

Agent k is the single run with seed ``cfg.seed + k``: its own env, replay memory D, Eval_net, Target_net,
optimizer state and random streams, initialised exactly as :class:`dqn_patrol.train.Trainer` initialises that
run. What is shared is only the *arithmetic*: the K networks are one :class:`dqn_patrol.learner.StackedLearner`
(the single run's learner is the same class with K = 1), the K envs are one
:class:`dqn_patrol.vector_env.PatrolRingVectorEnv` (each row exactly its seed's env), the K replay memories are
one array of transition rows, and one optimizer step updates all K agents' flat buffer at once. Nothing one agent
computes reads another agent's numbers, so agent k's losses, metrics and weights are those of its single run
(tests/test_batched.py checks them bit for bit, and all 50 runs of Table 2 agree with their single runs).

Each seed is written as a run of its own into ``run_dir / f"seed{seed}"``: ``metrics.json`` (the keys of
``Trainer.metrics()``), ``losses.npy``, TensorBoard events under ``tb/`` (the single run's tags) and a
``checkpoint.pt`` in the single run's format, so ``python -m dqn_patrol.evaluate RUN_DIR/seedS`` works on it.
Those files are produced by the seed's own ``Trainer`` (built but never looped): the batch only replaces the
loop of Algorithm 1, so metrics, logging and checkpoints cannot drift from the single-agent path.

Lockstep. All agents start together and step together, so every agent still training has taken the same
number of env steps and learning steps: learning (every ``learn_every`` env steps after ``learn_start``), the
Target_net copy (every ``replace_target_iter`` learning steps) and the mu schedule happen for all of them at
the same step, as in each single run. An agent stops on its own budget (``max_episodes``), on a completed
greedy patrol (``stop_on_loop``) or at ``max_env_steps``: its metrics, losses and checkpoint are written at
that moment and it is removed from the batch, so it never changes again while the others go on.

Times. The batch's wall time is shared out among the agents training at each moment: while n agents train,
each is charged 1/n of every second. A seed's ``operation_time_s`` (and ``first_greedy_loop_time_s``) is what it
was charged up to its stop (to its first completed greedy patrol), so the seeds' times add up to the batch's
wall time, and a seed that trains twice as many steps as another is charged about twice as much. It is the
cost of the seed's run in batched mode, lower than its single run's time by the batch's speed-up.

Not resumable, but finished runs are kept. A batch writes no checkpoint before a seed stops
(``train.checkpoint_every`` is ignored). Started again on the same run dir, :func:`train_batched` reports the
seeds whose run finished (as the single run does: their checkpoint is marked finished and its config must be
this one) and trains the others together; a seed directory holding an unfinished run is refused (delete it or
use a new run dir).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.agent import DQNAgent
from dqn_patrol.checkpoint import CheckpointError, load_checkpoint
from dqn_patrol.config import Config, validate
from dqn_patrol.learner import StackedLearner, flush_denormals, greedy_actions
from dqn_patrol.replay import Batch, field_views, preallocate, row_width, sample_indices, unpack
from dqn_patrol.schedule import mu_at
from dqn_patrol.train import CHECKPOINT, METRICS, Trainer, TrainingError, make_env
from dqn_patrol.vector_env import PatrolRingVectorEnv

DIVERGED = "loss_not_finite"  # a stop reason that writes no results and fails the batch at its end

# ------------------------------------------------------------------------------------------- replay


class BatchedReplay:
    """K replay memories D (Algorithm 1, line 1), preallocated, slot-major: ``rows[slot, agent]`` (N, K, row_width).

    Rows are laid out as in :class:`dqn_patrol.replay.ReplayMemory`. The agents write in lockstep, so one write
    position and one size serve all of them, and one step's K transitions land side by side. Sampling draws each
    agent's uniforms from that agent's own generator with the call ``ReplayMemory.sample`` makes, so agent k sees
    the minibatches of its single run, and gathers all K minibatches at once.
    """

    def __init__(self, num_agents: int, capacity: int, obs_dim: int) -> None:
        self.capacity, self.obs_dim = capacity, obs_dim
        self.rows = preallocate((capacity, num_agents, row_width(obs_dim)), np.float32)
        self.fields = field_views(self.rows, obs_dim)
        self.flat = self.rows.reshape(capacity * num_agents, -1)  # row (slot, agent) at slot * K + agent (a view)
        self.pos = 0
        self.size = 0

    def add(
        self,
        agents: np.ndarray,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store one transition (s_t, a_t, r_t, s_{t+1}) for each of ``agents`` (indices, in row order)."""
        i, f = self.pos, self.fields
        f["obs"][i, agents] = obs
        f["actions"][i, agents] = actions
        f["rewards"][i, agents] = rewards
        f["next_obs"][i, agents] = next_obs
        f["terminated"][i, agents] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, agents: np.ndarray, rngs: Sequence[np.random.Generator], batch_size: int) -> Batch:
        """A minibatch for each of ``agents``: a Batch whose arrays have a leading agent axis, (K, B, ...)."""
        uniform = np.stack([rng.random(batch_size) for rng in rngs])  # each agent's own draw
        flat_rows = sample_indices(uniform, self.size) * self.rows.shape[1] + agents[:, None]
        # np.take on the flat view gathers the same rows as rows[slots, agents] in about 2/3 of the time.
        return unpack(np.take(self.flat, flat_rows, axis=0), self.obs_dim)

    def storage(self, agent: int) -> np.ndarray:
        """Agent ``agent``'s column, (N, row_width): the storage of its seed's own ``ReplayMemory`` (a view)."""
        return self.rows[:, agent]


# ------------------------------------------------------------------------------------------- seeds


class SeedAgent:
    """Agent k of a batch, seen from its own ``Trainer``: the attributes the Trainer reads outside its loop.

    The Trainer's metrics, greedy checks, logging and checkpoint use only ``greedy``, ``learn_steps`` and
    ``state_dict()`` of its agent; this stand-in answers them from the batch, so that code runs unchanged.
    """

    def __init__(self, agent: DQNAgent, batch: BatchedTrainer, index: int) -> None:
        self.original = agent  # holds the exploration generator and the hyperparameters
        self.batch = batch
        self.index = index
        self.learn_steps = 0

    @property
    def greedy(self) -> Callable[[np.ndarray], int]:
        """The greedy policy on the weights as they are now (read once per patrol by ``greedy_patrol``).

        The same K = 1 computation as ``DQNAgent.greedy`` on this agent's slice, so the patrol is the single
        run's patrol.
        """
        layers = self.batch.learner.row_layers(self.batch.row(self.index))
        return lambda obs: int(greedy_actions(layers, obs[None])[0])

    def state_dict(self) -> dict[str, Any]:
        """``DQNAgent.state_dict()`` for this agent, so the checkpoint loads like a single run's."""
        learner, row = self.batch.learner, self.batch.row(self.index)
        return {
            "eval_net": learner.net_state(row),
            "target_net": learner.net_state(row, target=True),
            "optimizer": learner.optimizer_state(row, list(self.original.eval_net.parameters())),
            "rng": self.original.rng.bit_generator.state,
            "learn_steps": self.learn_steps,
        }


class BatchedTrainer:
    """K runs of Algorithm 1 in lockstep; :meth:`run` trains them and returns each seed's metrics."""

    def __init__(self, cfg: Config, run_dir: Path, seeds: Sequence[int] | None = None) -> None:
        validate(cfg)
        self.cfg, self.run_dir = cfg, run_dir
        seeds = list(seeds) if seeds is not None else batch_seeds(cfg)
        self.seed_dirs = [run_dir / f"seed{s}" for s in seeds]
        for d in self.seed_dirs:
            if (d / CHECKPOINT).exists() or (d / METRICS).exists():
                raise CheckpointError(
                    f"{d} holds an unfinished run: batched runs are restarted, not resumed; "
                    "delete the seed directory or use a new run dir"
                )
        if cfg.train.checkpoint_every:
            print("train.checkpoint_every is ignored by batched runs (they are not resumable)", file=sys.stderr)
        self.replay = BatchedReplay(len(seeds), cfg.agent.memory_size, make_env(cfg).obs_dim)
        # Each seed's own Trainer builds its env, eval env, memory generator, exploration generator and
        # Eval_net exactly as the single run with that seed would (torch.manual_seed(seed) first); its replay
        # memory is its column of the batch's arrays, so at its stop the memory is already in place.
        self.trainers = [
            Trainer(dataclasses.replace(cfg, seed=s), d, replay_storage=self.replay.storage(k))
            for k, (s, d) in enumerate(zip(seeds, self.seed_dirs, strict=True))
        ]
        agents = [t.agent for t in self.trainers]
        a = cfg.agent
        self.learner = StackedLearner(
            [agent.eval_net for agent in agents],
            optimizer=a.optimizer,
            lr=a.lr,
            gamma=a.gamma,
            replace_target_iter=a.replace_target_iter,
        )
        self.seed_agents = [SeedAgent(agent, self, k) for k, agent in enumerate(agents)]
        for t, seed_agent in zip(self.trainers, self.seed_agents, strict=True):
            t.agent = seed_agent  # type: ignore[assignment]  # the Trainer's agent, answered from the batch
        # The envs are stepped as one PatrolRingVectorEnv, built from the seeds' own envs when training starts
        # (the greedy patrols run on each seed's own eval env, as in its single run).
        self.envs: PatrolRingVectorEnv | None = None
        self.active = list(range(len(seeds)))  # seed indices still training; batch row j holds active[j]
        self.results: list[dict[str, Any] | None] = [None] * len(seeds)
        self.writers: list[Any] = []
        self.failures: list[str] = []  # seeds whose loss stopped being finite
        self.charged = [0.0] * len(seeds)  # wall seconds charged to each seed (module docstring, "Times")
        self.phase_start = 0.0  # when the active set last changed

    def charge(self, index: int) -> float:
        """The wall seconds charged to seed ``index`` so far (its share of every second since the start)."""
        return self.charged[index] + (time.perf_counter() - self.phase_start) / len(self.active)

    def row(self, index: int) -> int:
        """The batch row of seed ``index`` while it trains."""
        return self.active.index(index)

    def run(self) -> list[dict[str, Any]]:
        from torch.utils.tensorboard import SummaryWriter  # deferred: it costs a second to import

        for d in self.seed_dirs:
            d.mkdir(parents=True, exist_ok=True)
        # purge_step=0 hides the events of a killed earlier attempt in the same directory.
        self.writers = [
            SummaryWriter(str(d / "tb"), purge_step=0 if (d / "tb").exists() else None) for d in self.seed_dirs
        ]
        bar = self._progress_bar()
        self.phase_start = time.perf_counter()
        try:
            with flush_denormals():  # as the single run (Trainer.run)
                self._loop(bar)
        finally:
            for w in self.writers:
                w.close()
            if bar is not None:
                bar.close()
        if self.failures:
            raise TrainingError(
                "; ".join(self.failures) + f" (no results for them; the other seeds are in {self.run_dir})"
            )
        return [r for r in self.results if r is not None]

    def _loop(self, bar: Any) -> None:
        a, t = self.cfg.agent, self.cfg.train
        eps, n_actions = a.epsilon_greedy, self.seed_agents[0].original.n_actions
        if t.max_episodes <= 0:
            self._stop(dict.fromkeys(range(len(self.active)), "max_episodes"))
            return
        for k in self.active:
            self.trainers[k].env.reset()  # s_1 of every agent, by its single run's own first reset
            self.trainers[k].progress.in_episode = True
        envs = self.envs = PatrolRingVectorEnv([self.trainers[k].env for k in self.active])
        obs = envs.observe()
        returns = np.zeros(len(self.active))  # each agent's episode return and length so far
        lengths = np.zeros(len(self.active), dtype=np.int64)
        env_steps, mu = 0, envs.mu
        while self.active:
            # The agents still training, in batch-row order (rebuilt only when some stop).
            trainers = [self.trainers[k] for k in self.active]
            progress = [tr.progress for tr in trainers]
            writers = [self.writers[k] for k in self.active]
            seed_agents = [self.seed_agents[k] for k in self.active]
            explore_rngs = [ag.original.rng for ag in seed_agents]
            replay_rngs = [tr.memory.rng for tr in trainers]
            rows = np.asarray(self.active)
            stops: dict[int, str] = {}  # batch row -> stop reason
            while not stops:
                if t.max_env_steps is not None and env_steps >= t.max_env_steps:
                    stops = dict.fromkeys(range(len(trainers)), "max_env_steps")
                    break
                # ---- Algorithm 1, one step t, for every agent --------------------------------------------
                greedy = self.learner.greedy(obs).tolist()  # a = argmax_a Q(s_t, a; theta_k), one forward pass
                actions = np.array(  # DQNAgent.act, each agent with its own generator
                    [
                        g if rng.random() < eps else int(rng.integers(n_actions))
                        for g, rng in zip(greedy, explore_rngs, strict=True)
                    ]
                )
                next_obs, rewards, terminated, truncated, loop_completed = envs.step(actions)  # r_t, s_{t+1}
                self.replay.add(rows, obs, actions, rewards, next_obs, terminated)  # store (s_t, a_t, r_t, s_{t+1})
                env_steps += 1
                returns += rewards
                lengths += 1
                if env_steps > a.learn_start and env_steps % a.learn_every == 0:
                    batch = self.replay.sample(rows, replay_rngs, a.batch_size)  # a minibatch for each agent
                    losses = self.learner.learn(*batch)  # y_j and a gradient step on L for each agent
                    if not np.isfinite(losses).all():  # as the single run, a diverged agent fails (no results)
                        stops.update(dict.fromkeys(np.flatnonzero(~np.isfinite(losses)).tolist(), DIVERGED))
                    steps = self.learner.learn_steps
                    new_mu = mu_at(steps, self.cfg.mu, self.cfg.variant.mu_switch_step)
                    if new_mu != mu:
                        mu = envs.mu = new_mu
                    for tr, ag, writer, loss in zip(trainers, seed_agents, writers, losses.tolist(), strict=True):
                        ag.learn_steps = steps
                        tr.progress.losses.append(loss)
                        tr._log_learn(writer, loss)
                obs = next_obs
                # -----------------------------------------------------------------------------------------
                resets = []
                for j in np.flatnonzero(terminated | truncated).tolist():
                    if j in stops:
                        continue
                    tr, p = trainers[j], progress[j]
                    p.env_steps, p.episode_return, p.episode_length = env_steps, float(returns[j]), int(lengths[j])
                    p.in_episode = False
                    p.episode += 1
                    tr._end_episode({"loop_completed": bool(loop_completed[j])})
                    check = loop_completed[j] or p.episode % t.eval_every == 0
                    # _greedy_check reads perf_counter() - started as the seed's time: make that its charge.
                    started = time.perf_counter() - self.charge(self.active[j])
                    if check and self.learner.learn_steps > 0 and tr._greedy_check(started) and t.stop_on_loop:
                        stops[j] = "greedy_loop_completed"
                    elif p.episode >= t.max_episodes:
                        stops[j] = "max_episodes"
                    else:
                        resets.append(j)
                        p.in_episode = True
                if resets:
                    obs[resets] = envs.reset(np.asarray(resets))  # s_1 of those agents' next episodes
                    returns[resets], lengths[resets] = 0.0, 0
                if bar is not None and env_steps % 100 == 0:
                    bar.update(100)
            for j, p in enumerate(progress):  # the counters the loop kept in arrays, for the runs that stop now
                p.env_steps, p.episode_return, p.episode_length = env_steps, float(returns[j]), int(lengths[j])
            keep = [j for j in range(len(trainers)) if j not in stops]
            obs, returns, lengths = obs[keep], returns[keep], lengths[keep]
            self._stop(stops)
            if bar is not None:
                bar.set_postfix(training=len(self.active), refresh=False)

    def _stop(self, stops: dict[int, str]) -> None:
        """Write the runs at batch rows ``stops`` as they are now, then drop them from the batch."""
        now = time.perf_counter()
        share = (now - self.phase_start) / len(self.active)
        for k in self.active:
            self.charged[k] += share
        self.phase_start = now
        for j, reason in stops.items():
            k = self.active[j]
            tr = self.trainers[k]
            if reason == DIVERGED:
                loss = tr.progress.losses[-1]
                self.failures.append(
                    f"seed {tr.cfg.seed}: loss became {loss} at learning step {self.learner.learn_steps}"
                )
                self.writers[k].close()
                continue
            tr.progress.stop_reason = reason
            tr.progress.elapsed_s = self.charged[k]
            if self.envs is not None:
                self.envs.write_state(j, tr.env)  # the env as the single run leaves it
            tr.memory.pos, tr.memory.size = self.replay.pos, self.replay.size  # its contents are its column
            self.results[k] = tr._finish()  # metrics.json, losses.npy and checkpoint.pt, as the single run
            self.writers[k].close()
        keep = [j for j in range(len(self.active)) if j not in stops]
        if keep:
            self.learner.keep(keep)
            if self.envs is not None:
                self.envs.keep(keep)
        self.active = [self.active[j] for j in keep]

    def _progress_bar(self) -> Any:
        if not self.cfg.train.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.cfg.train.max_env_steps, unit="step", desc=f"train x{len(self.active)}")


def batch_seeds(cfg: Config) -> list[int]:
    """The seeds of a batch: ``cfg.seed .. cfg.seed + train.num_seeds - 1``."""
    return [cfg.seed + k for k in range(cfg.train.num_seeds)]


def train_batched(cfg: Config, run_dir: Path) -> list[dict[str, Any]]:
    """Train the seeds of ``cfg`` in lockstep; seed s goes to ``run_dir / f"seed{s}"``.

    Seeds whose run already finished there are reported, not retrained (``Trainer.run`` checks their config);
    the others train as one batch. Returns the metrics of every seed in seed order (each also in its
    ``metrics.json``).
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    seeds = batch_seeds(cfg)
    results: dict[int, dict[str, Any]] = {}
    for s in seeds:
        d = run_dir / f"seed{s}"
        if (d / CHECKPOINT).exists() and load_checkpoint(d / CHECKPOINT).get("finished"):
            results[s] = Trainer(dataclasses.replace(cfg, seed=s), d).run()  # "run already finished"
    todo = [s for s in seeds if s not in results]
    if todo:
        results.update(zip(todo, BatchedTrainer(cfg, run_dir, todo).run(), strict=True))
    return [results[s] for s in seeds]
