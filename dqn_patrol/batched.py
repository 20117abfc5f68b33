"""``train.num_seeds=K``: K independent runs of Algorithm 1 trained in lockstep in one process.

Agent k is the single run with seed ``cfg.seed + k``: its own env, replay memory D, Eval_net, Target_net,
optimizer state and random streams, initialised exactly as :class:`dqn_patrol.train.Trainer` initialises that
run. What is shared is only the *arithmetic*: the K Eval_nets are stacked tensors (layer weights of shape
(K, in, out)) evaluated with one ``torch.baddbmm`` per layer, the K replay memories are one array per field,
and one optimizer steps all K agents at once. Nothing one agent computes reads another agent's numbers; agent
k's losses, metrics and weights come out bit for bit those of its single run in tests/test_batched.py and in 48 of
the 50 Table 2 runs; two long mu = 0.5 runs in a batch of 10 parted from their single runs after ~8,000 learning
steps (floating-point rounding, not yet traced).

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

Times. ``operation_time_s`` (and ``first_greedy_loop_time_s``) of a seed are wall seconds from the start of
the batch to that seed's stop (to its first completed greedy patrol); they include the time spent on the other
agents of the batch, so they are not comparable with a single run's times.

Not resumable. Batched runs are restarted, not resumed: ``train.checkpoint_every`` is ignored, and a seed
directory that already holds results is refused (delete it or use a new run dir).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dqn_patrol.agent import DQNAgent, td_target
from dqn_patrol.checkpoint import CheckpointError
from dqn_patrol.config import Config, validate
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.maps import Cell
from dqn_patrol.networks import QNetwork, numpy_forward
from dqn_patrol.optim import rmsprop_step, rmsprop_step_applies
from dqn_patrol.replay import Batch
from dqn_patrol.schedule import mu_at
from dqn_patrol.train import CHECKPOINT, METRICS, Trainer, TrainingError

DIVERGED = "loss_not_finite"  # a stop reason that writes no results and fails the batch at its end

# Elementwise optimizers only: their step on one entry of a parameter reads only that entry, its gradient
# and its own state, which is what keeps the agents of one stacked parameter independent (see BatchedDQN).
ELEMENTWISE_OPTIMIZERS = (torch.optim.SGD, torch.optim.RMSprop, torch.optim.Adam)


# ------------------------------------------------------------------------------------------- networks


def stack_param(single: torch.Tensor) -> torch.Tensor:
    """One agent's nn.Linear tensor in the stacked layout: weight (out, in) -> (in, out), bias (out,) -> (1, out)."""
    return single.t() if single.dim() == 2 else single.unsqueeze(0)


def unstack_param(stacked: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    """Inverse of :func:`stack_param` for one agent's slice, back to the nn.Linear tensor of ``shape``."""
    return stacked.t().contiguous() if len(shape) == 2 else stacked.reshape(shape).clone()


def stacked_forward(params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """K QNetworks at once: ``x`` (K, M, obs_dim) -> Q (K, M, n_actions); ``params`` = [W1, b1, W2, b2, ...]."""
    last = len(params) - 2
    for i in range(0, len(params), 2):
        x = torch.baddbmm(params[i + 1], x, params[i])  # b + x @ W for every agent in one call
        if i < last:
            x = x.relu()
    return x


def stack_qnetworks(nets: Sequence[QNetwork]) -> list[torch.Tensor]:
    """The parameters of K QNetworks (same shapes) stacked along a new leading agent axis."""
    for net in nets:
        for module in net.net:
            if not isinstance(module, nn.Linear | nn.ReLU):
                raise TypeError(f"batched training stacks Linear/ReLU QNetworks only, found {module}")
    per_net = [[stack_param(p.detach()) for p in net.parameters()] for net in nets]
    return [torch.stack(group).contiguous() for group in zip(*per_net, strict=True)]


# ----------------------------------------------------------------------------------------- learning


class BatchedDQN:
    """The Eval_nets, Target_nets and the one optimizer of K agents; ``learn`` is Algorithm 1's update for all.

    Independence of the agents under one optimizer. The loss stepped is ``sum_k L_k`` where ``L_k`` is agent
    k's own eq. (5), the mean squared TD error over *its* minibatch. ``L_j`` does not depend on agent k's
    parameters for ``j != k``, so the gradient of the sum with respect to agent k's slice of every stacked
    parameter is exactly ``dL_k / d theta_k``. SGD, RMSprop and Adam update each entry of a tensor from that
    entry's gradient and that entry's own state (square averages, moments) only, with the same scalar step
    count, so agent k's slice takes exactly the step its single run's optimizer would take. (A mean over
    agents would scale each agent's gradient by 1/K; a non-elementwise optimizer or a global gradient-norm
    clip would couple them: neither is allowed here.)
    """

    def __init__(
        self, agents: Sequence[DQNAgent], *, gamma: float, replace_target_iter: int, device: torch.device
    ) -> None:
        template = agents[0].optimizer
        if not isinstance(template, ELEMENTWISE_OPTIMIZERS):
            raise TypeError(f"batched training needs an elementwise optimizer, not {type(template).__name__}")
        self.gamma = gamma
        self.replace_target_iter = replace_target_iter
        self.device = device
        named = list(agents[0].eval_net.named_parameters())
        self.param_names = [name for name, _ in named]
        self.param_shapes = [p.shape for _, p in named]
        self.optimizer_class, self.optimizer_defaults = type(template), template.defaults  # DQNAgent's own
        self.params = [nn.Parameter(t.to(device)) for t in stack_qnetworks([a.eval_net for a in agents])]
        self.target = [p.detach().clone() for p in self.params]  # Target_net <- Eval_net, as in DQNAgent
        self.optimizer = self._make_optimizer()
        self.fast_rmsprop = rmsprop_step_applies(self.optimizer)
        self.learn_steps = 0

    def _make_optimizer(self) -> torch.optim.Optimizer:
        """The optimizer class and hyperparameters of DQNAgent (RMSprop(lr, alpha=0.9) by default)."""
        return self.optimizer_class(self.params, **self.optimizer_defaults)

    @torch.no_grad()
    def greedy_actions(self, obs: np.ndarray) -> list[int]:
        """argmax_a Q(s, a; theta_k) for each agent's own observation, ``obs`` (K, obs_dim): one forward pass.

        DQNAgent.greedy computes the same Q values through numpy; the two may differ in the last bit, which
        could flip an argmax only between two actions tied to that bit (never seen in our checks).
        """
        q = stacked_forward(self.params, torch.from_numpy(obs).to(self.device).unsqueeze(1))
        return q.squeeze(1).argmax(dim=1).tolist()

    def learn(self, batch: Batch) -> np.ndarray:
        """One gradient step of Algorithm 1 for every agent on its own minibatch; returns each agent's loss."""
        if self.learn_steps % self.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        obs, next_obs = (torch.from_numpy(x).to(self.device) for x in (batch.obs, batch.next_obs))  # (K, B, D)
        actions, rewards, terminated = (
            torch.from_numpy(x).to(self.device) for x in (batch.actions, batch.rewards, batch.terminated)
        )  # (K, B) each

        with torch.no_grad():
            next_q = stacked_forward(self.target, next_obs)  # (K, B, A)
            y = td_target(rewards.flatten(), next_q.flatten(0, 1), terminated.flatten(), self.gamma)  # eq. (4)
        q = stacked_forward(self.params, obs).gather(2, actions.unsqueeze(2)).squeeze(2)  # Q(s_j, a_j; theta_k)
        losses = nn.functional.mse_loss(q, y.view_as(q), reduction="none").mean(dim=1)  # eq. (5) per agent

        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()  # each agent's slice gets its own dL_k/dtheta_k (class docstring)
        if self.fast_rmsprop:
            rmsprop_step(self.optimizer)  # eq. (6) for every agent
        else:
            self.optimizer.step()
        self.learn_steps += 1
        return losses.detach().cpu().numpy()

    def sync_target(self) -> None:
        with torch.no_grad():
            for t, p in zip(self.target, self.params, strict=True):
                t.copy_(p)

    def keep(self, rows: Sequence[int]) -> None:
        """Drop every agent but ``rows`` (positions in the batch), with its optimizer state."""
        index = torch.as_tensor(list(rows), dtype=torch.long, device=self.device)
        old = self.optimizer.state_dict()
        self.params = [nn.Parameter(p.detach()[index].clone()) for p in self.params]
        self.target = [t[index].clone() for t in self.target]
        self.optimizer = self._make_optimizer()
        state = {i: {k: _take(v, index) for k, v in s.items()} for i, s in old["state"].items()}
        self.optimizer.load_state_dict({"state": state, "param_groups": old["param_groups"]})

    # ------------------------------------------------------------------- one agent, in DQNAgent's format

    def eval_net_state(self, row: int) -> dict[str, torch.Tensor]:
        """Agent ``row``'s Eval_net as a QNetwork state_dict."""
        return self._net_state([p.detach() for p in self.params], row)

    def target_net_state(self, row: int) -> dict[str, torch.Tensor]:
        return self._net_state(self.target, row)

    def _net_state(self, tensors: Sequence[torch.Tensor], row: int) -> dict[str, torch.Tensor]:
        parts = zip(self.param_names, self.param_shapes, tensors, strict=True)
        return {name: unstack_param(t[row], shape).cpu() for name, shape, t in parts}

    def optimizer_state(self, row: int) -> dict[str, Any]:
        """Agent ``row``'s optimizer state as its single run's optimizer ``state_dict()`` would hold it."""
        sd = self.optimizer.state_dict()
        state = {
            i: {k: unstack_param(v[row], self.param_shapes[i]).cpu() if _per_agent(v) else v for k, v in s.items()}
            for i, s in sd["state"].items()
        }
        return {"state": state, "param_groups": sd["param_groups"]}

    def numpy_policy(self, row: int) -> Callable[[np.ndarray], int]:
        """Agent ``row``'s greedy policy on one observation: DQNAgent.greedy's numpy forward on a copy of its weights.

        Made once per greedy patrol (patrols run between learning steps), in the single run's layout, so the
        patrol computes what the single run's patrol computes.
        """
        state = list(self.eval_net_state(row).values())  # W1, b1, W2, b2, ... as in QNetwork
        layers = [(w.numpy(), b.numpy()) for w, b in zip(state[0::2], state[1::2], strict=True)]
        return lambda obs: int(np.argmax(numpy_forward(layers, obs)))


def _per_agent(v: Any) -> bool:
    return isinstance(v, torch.Tensor) and v.dim() > 0


def _take(v: Any, index: torch.Tensor) -> Any:
    return v[index].clone() if _per_agent(v) else v


# ------------------------------------------------------------------------------------------- replay


class BatchedReplay:
    """K replay memories D (Algorithm 1, line 1), preallocated, slot-major: ``obs[slot, agent]`` is (N, K, obs_dim).

    The agents write in lockstep, so one write position and one size serve all of them, and one step's K
    transitions land side by side (one contiguous write per array). Sampling draws each agent's indices from
    that agent's own generator with the call ``ReplayMemory.sample`` makes, so agent k sees the minibatches of
    its single run.
    """

    def __init__(self, num_agents: int, capacity: int, obs_dim: int) -> None:
        n, k = capacity, num_agents
        self.capacity = capacity
        self.obs = np.zeros((n, k, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((n, k, obs_dim), dtype=np.float32)
        self.actions = np.zeros((n, k), dtype=np.int64)
        self.rewards = np.zeros((n, k), dtype=np.float32)
        self.terminated = np.zeros((n, k), dtype=bool)
        self.pos = 0
        self.size = 0

    def add(
        self,
        agents: np.ndarray,
        obs: np.ndarray,
        actions: list[int],
        rewards: list[float],
        next_obs: np.ndarray,
        terminated: list[bool],
    ) -> None:
        """Store one transition (s_t, a_t, r_t, s_{t+1}) for each of ``agents`` (indices, in row order)."""
        i = self.pos
        self.obs[i, agents] = obs
        self.actions[i, agents] = actions
        self.rewards[i, agents] = rewards
        self.next_obs[i, agents] = next_obs
        self.terminated[i, agents] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, agents: np.ndarray, rngs: Sequence[np.random.Generator], batch_size: int) -> Batch:
        """A minibatch for each of ``agents``: a Batch whose arrays have a leading agent axis, (K, B, ...)."""
        idx = np.stack([rng.integers(0, self.size, size=batch_size) for rng in rngs])  # each agent's own draw
        a = agents[:, None]
        return Batch(
            self.obs[idx, a], self.actions[idx, a], self.rewards[idx, a], self.next_obs[idx, a], self.terminated[idx, a]
        )

    def state_dict(self, agent: int) -> dict[str, Any]:
        """Agent ``agent``'s memory in ``ReplayMemory.state_dict()``'s format."""
        n = self.size
        keys = ("obs", "next_obs", "actions", "rewards", "terminated")
        return {**{key: getattr(self, key)[:n, agent] for key in keys}, "pos": self.pos, "size": n}


# -------------------------------------------------------------------------------------------- envs


def memoise_observations(envs: Sequence[PatrolRingEnv]) -> None:
    """Make ``observe()`` of ``envs`` (one env config) a lookup, shared by all of them, keyed by (cell, segment).

    ``PatrolRingEnv.observe`` builds the PTZ window with a dozen small numpy calls, about half the cost of a
    step. What it reads is the robot's cell, the target and the grid, and the last two are fixed by the
    segment (the blocked cells are those of the targets already reached), so each (cell, segment) has one
    observation; it is computed by the env itself on first sight and shared read-only. The test suite
    checks that memoised envs give the same observations and the same training run as plain ones.
    """
    memo: dict[tuple[Cell, int], np.ndarray] = {}
    for env in envs:
        env.observe = _memoised(env, env.observe, memo)  # type: ignore[method-assign]


def _memoised(
    env: PatrolRingEnv, observe: Callable[[], np.ndarray], memo: dict[tuple[Cell, int], np.ndarray]
) -> Callable[[], np.ndarray]:
    def lookup() -> np.ndarray:
        key = (env.agent_pos, env.segment)
        obs = memo.get(key)
        if obs is None:
            obs = memo[key] = observe()
            obs.flags.writeable = False
        return obs

    return lookup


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
        """The greedy policy with the weights as they are now (read once per patrol by ``greedy_patrol``)."""
        return self.batch.learner.numpy_policy(self.batch.row(self.index))

    def state_dict(self) -> dict[str, Any]:
        """``DQNAgent.state_dict()`` for this agent, so the checkpoint loads like a single run's."""
        learner, row = self.batch.learner, self.batch.row(self.index)
        return {
            "eval_net": learner.eval_net_state(row),
            "target_net": learner.target_net_state(row),
            "optimizer": learner.optimizer_state(row),
            "rng": self.original.rng.bit_generator.state,
            "learn_steps": self.learn_steps,
        }


class BatchedTrainer:
    """K runs of Algorithm 1 in lockstep; :meth:`run` trains them and returns each seed's metrics."""

    def __init__(self, cfg: Config, run_dir: Path, *, memo_observations: bool = True) -> None:
        validate(cfg)
        self.cfg, self.run_dir = cfg, run_dir
        seeds = [cfg.seed + k for k in range(cfg.train.num_seeds)]
        self.seed_dirs = [run_dir / f"seed{s}" for s in seeds]
        for d in self.seed_dirs:
            if (d / CHECKPOINT).exists() or (d / METRICS).exists():
                raise CheckpointError(
                    f"{d} already holds results: batched runs are restarted, not resumed; "
                    "delete the seed directories or use a new run dir"
                )
        if cfg.train.checkpoint_every:
            print("train.checkpoint_every is ignored by batched runs (they are not resumable)", file=sys.stderr)
        # Each seed's own Trainer builds its env, eval env, memory generator, exploration generator and
        # Eval_net exactly as the single run with that seed would (torch.manual_seed(seed) first).
        self.trainers = [
            Trainer(dataclasses.replace(cfg, seed=s), d) for s, d in zip(seeds, self.seed_dirs, strict=True)
        ]
        agents = [t.agent for t in self.trainers]
        self.learner = BatchedDQN(
            agents, gamma=cfg.agent.gamma, replace_target_iter=cfg.agent.replace_target_iter, device=agents[0].device
        )
        self.seed_agents = [SeedAgent(agent, self, k) for k, agent in enumerate(agents)]
        for t, seed_agent in zip(self.trainers, self.seed_agents, strict=True):
            t.agent = seed_agent  # type: ignore[assignment]  # the Trainer's agent, answered from the batch
        if memo_observations:
            memoise_observations([env for t in self.trainers for env in (t.env, t.eval_env)])
        obs_dim = self.trainers[0].memory.obs.shape[1]  # the Trainer sized it from the env
        self.replay = BatchedReplay(len(seeds), cfg.agent.memory_size, obs_dim)
        self.active = list(range(len(seeds)))  # seed indices still training; batch row j holds active[j]
        self.results: list[dict[str, Any] | None] = [None] * len(seeds)
        self.writers: list[Any] = []
        self.failures: list[str] = []  # seeds whose loss stopped being finite
        self.started = 0.0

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
        # Subnormal floats (square averages decaying towards 0, tiny gradients) take a slow microcode path on
        # x86, a third of a learning step at K=32; flushing them to zero left every loss bit-identical to the
        # single runs in our checks (tests/test_batched.py). torch has no getter: we restore the default.
        flushing = torch.set_flush_denormal(True)
        self.started = time.perf_counter()
        try:
            self._loop(bar)
        finally:
            if flushing:
                torch.set_flush_denormal(False)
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
        obs = np.stack([self.trainers[k].env.reset()[0] for k in self.active])  # s_1 of every agent
        for k in self.active:
            self.trainers[k].progress.in_episode = True
        env_steps, mu = 0, self.trainers[0].env.mu
        while self.active:
            # The agents still training, in batch-row order (rebuilt only when some stop).
            trainers = [self.trainers[k] for k in self.active]
            envs = [tr.env for tr in trainers]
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
                greedy = self.learner.greedy_actions(obs)  # a = argmax_a Q(s_t, a; theta_k), one forward pass
                next_obs, actions, rewards, terminated, ended = [], [], [], [], []
                for j, (env, rng, p) in enumerate(zip(envs, explore_rngs, progress, strict=True)):
                    action = greedy[j] if rng.random() < eps else int(rng.integers(n_actions))  # DQNAgent.act
                    o, r, term, trunc, info = env.step(action)  # r_t, s_{t+1}
                    next_obs.append(o)
                    actions.append(action)
                    rewards.append(r)
                    terminated.append(term)
                    p.env_steps += 1
                    p.episode_return += r
                    p.episode_length += 1
                    if term or trunc:
                        ended.append((j, info))
                nxt = np.stack(next_obs)
                self.replay.add(rows, obs, actions, rewards, nxt, terminated)  # store (s_t, a_t, r_t, s_{t+1})
                env_steps += 1
                if env_steps > a.learn_start and env_steps % a.learn_every == 0:
                    batch = self.replay.sample(rows, replay_rngs, a.batch_size)  # a minibatch for each agent
                    losses = self.learner.learn(batch)  # y_j and a gradient step on L for each agent
                    if not np.isfinite(losses).all():  # as the single run, a diverged agent fails (no results)
                        stops.update(dict.fromkeys(np.flatnonzero(~np.isfinite(losses)).tolist(), DIVERGED))
                    steps = self.learner.learn_steps
                    new_mu = mu_at(steps, self.cfg.mu, self.cfg.variant.mu_switch_step)
                    if new_mu != mu:
                        mu = new_mu
                        for env in envs:
                            env.mu = mu
                    for tr, ag, writer, loss in zip(trainers, seed_agents, writers, losses.tolist(), strict=True):
                        ag.learn_steps = steps
                        tr.progress.losses.append(loss)
                        tr._log_learn(writer, loss)
                obs = nxt
                # -----------------------------------------------------------------------------------------
                for j, info in ended:
                    if j in stops:
                        continue
                    tr, p = trainers[j], progress[j]
                    p.in_episode = False
                    p.episode += 1
                    tr._end_episode(info)
                    check = info["loop_completed"] or p.episode % t.eval_every == 0
                    if check and self.learner.learn_steps > 0 and tr._greedy_check(self.started) and t.stop_on_loop:
                        stops[j] = "greedy_loop_completed"
                    elif p.episode >= t.max_episodes:
                        stops[j] = "max_episodes"
                    else:
                        obs[j] = envs[j].reset()[0]  # s_1 of the agent's next episode
                        p.in_episode, p.episode_return, p.episode_length = True, 0.0, 0
                if bar is not None and env_steps % 100 == 0:
                    bar.update(100)
            obs = obs[[j for j in range(len(trainers)) if j not in stops]]
            self._stop(stops)
            if bar is not None:
                bar.set_postfix(training=len(self.active), refresh=False)

    def _stop(self, stops: dict[int, str]) -> None:
        """Write the runs at batch rows ``stops`` as they are now, then drop them from the batch."""
        now = time.perf_counter() - self.started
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
            tr.progress.elapsed_s = now
            memory = tr.memory.state_dict()  # the memory's own keys (its generator state), then its contents
            memory.update(self.replay.state_dict(k))
            tr.memory.load_state_dict(memory)
            self.results[k] = tr._finish()  # metrics.json, losses.npy and checkpoint.pt, as the single run
            self.writers[k].close()
        keep = [j for j in range(len(self.active)) if j not in stops]
        if keep:
            self.learner.keep(keep)
        self.active = [self.active[j] for j in keep]

    def _progress_bar(self) -> Any:
        if not self.cfg.train.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.cfg.train.max_env_steps, unit="step", desc=f"train x{len(self.active)}")


def train_batched(cfg: Config, run_dir: Path, *, memo_observations: bool = True) -> list[dict[str, Any]]:
    """Train seeds ``cfg.seed .. cfg.seed + num_seeds - 1`` in lockstep; seed s goes to ``run_dir / f"seed{s}"``.

    Returns the metrics of every seed in seed order (each also written to its ``metrics.json``).
    ``memo_observations=False`` steps the envs without :func:`memoise_observations` (for comparisons).
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    return BatchedTrainer(cfg, run_dir, memo_observations=memo_observations).run()
