"""The Python API: ``dqn_patrol.train``, ``dqn_patrol.load_policy`` and ``dqn_patrol.evaluate``.

``train`` runs what ``python -m dqn_patrol.train OVERRIDES`` runs, into the same run dir unless told another,
and returns the run's directory and metrics; a bad override raises :class:`~dqn_patrol.config.ConfigError`
with the CLI's one-line message.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dqn_patrol.config import (
    Config,
    ConfigError,
    compose_run,
    describe_config_error,
    describe_mu,
    is_patrol,
    validate,
)

log = logging.getLogger("dqn_patrol")


@dataclass
class Run:
    """One seed's run dir and its ``metrics.json`` (docs/outputs.md)."""

    run_dir: Path
    metrics: dict[str, Any]


@dataclass
class Result:
    """What :func:`train` trained: the run dir, and one :class:`Run` per seed (one for ``train.num_seeds=1``)."""

    run_dir: Path
    runs: list[Run] = field(default_factory=list)

    @property
    def metrics(self) -> dict[str, Any]:
        """The metrics of a single-seed run (``runs[k].metrics`` for seed k of a batch)."""
        if len(self.runs) != 1:
            raise ValueError(f"{self.run_dir} holds {len(self.runs)} seeds: use .runs[k].metrics")
        return self.runs[0].metrics


def quiet_print(text: str) -> None:
    """Print ``text`` to stdout; where the reader has gone (a broken pipe), stdout goes to /dev/null from here on."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's own advice: its flush at exit then finds no broken pipe
        os.close(devnull)


def check_run(cfg: Config) -> None:
    """Every check a run of ``cfg`` passes before anything is made: its values (:func:`validate`), its map (parsed,
    its loop found) and its memory; :class:`ConfigError` with the one-line message otherwise."""
    from dqn_patrol.env.errors import SettingError
    from dqn_patrol.run.loop import make_env
    from dqn_patrol.run.memory import check_memory

    try:
        validate(cfg)
        env = make_env(cfg)  # parses the map file and finds its loop
        check_memory(cfg, env.obs_dim, env.n_actions)
    except ConfigError:
        raise
    except (SettingError, ValueError) as err:  # the map's and the env's own errors, in their one line
        raise ConfigError(str(err)) from None


def claim_run_dir(cfg: Config, run_dir: Path) -> None:
    """Make ``run_dir`` this process's (:func:`dqn_patrol.run.lock.acquire`: refused where another process
    writes it, a dir above it or one below it) and check the files in it the run will read, before any is read or
    written; the lock is held until :func:`dqn_patrol.run.lock.release` or the process's end."""
    from dqn_patrol.run.lock import acquire, release
    from dqn_patrol.run.schema import check_run_files

    acquire(run_dir)
    try:
        check_run_files(cfg, run_dir)
    except BaseException:
        release(run_dir)
        raise


def start_line(cfg: Config, run_dir: Path) -> str:
    k = cfg.train.num_seeds
    seeds = f"seed {cfg.seed}" if k == 1 else f"seeds {cfg.seed}..{cfg.seed + k - 1} in lockstep"
    algo = "" if cfg.algo == "dqn" else f", algo {cfg.algo}"
    from dqn_patrol.run.loop import make_env, make_patrol_env

    if not is_patrol(cfg):
        gym = make_env(cfg)
        return f"{cfg.env.id}{algo}, {seeds}; run dir {run_dir}\n{path_line(cfg, gym.obs_dim, gym.n_actions)}"
    env = make_patrol_env(cfg)
    return (
        f"{cfg.variant.name}: {describe_mu(cfg)}{algo}, {seeds}, {cfg.env.map} with "
        f"{plural(env.num_segments, 'segment')}; run dir {run_dir}\n{path_line(cfg, env.obs_dim, env.n_actions)}"
    )


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def path_line(cfg: Config, obs_dim: int, n_actions: int) -> str:
    """Which form computes the learning step's gradient, and why (the torch path where the numpy one stops)."""
    from dqn_patrol.dqn.learner import choose_path, make_network

    path, why = choose_path(cfg.agent, make_network(cfg.agent, obs_dim, n_actions), cfg.device)
    return f"learning step: {path} path ({why})"


def budget_note(cfg: Config) -> str | None:
    """A word before a run that stops at its first greedy loop, when the optimal policy never completes one.

    The optimum is exact (value iteration of the env's MDP, :mod:`dqn_patrol.optimum`, tens of milliseconds on
    ring30), at the run's constant mu; a mu schedule ends at 0, whose optimum completes the loop.
    """
    from dqn_patrol.optimum import describe, summary
    from dqn_patrol.run.loop import make_patrol_env

    t, v = cfg.train, cfg.variant
    if not is_patrol(cfg):
        return None
    if v.mu_switch_step is not None or not t.stop_on_loop or not 0.0 < cfg.agent.gamma < 1.0:
        return None
    env = make_patrol_env(cfg)
    patrol, seconds = describe(env, v.mu)
    if patrol.completed:
        return None
    steps = t.max_episodes * cfg.env.max_episode_steps
    budget = f"train.max_env_steps={t.max_env_steps}" if t.max_env_steps else f"train.max_episodes={t.max_episodes}"
    cap = "" if t.max_env_steps else f" (up to {steps:,} env steps; train.max_env_steps=N caps it)"
    return (
        f"note: at mu = {v.mu:g}, gamma = {cfg.agent.gamma:g} the optimal policy (exact value iteration, "
        f"{1000 * seconds:.0f} ms)\n  {summary(patrol, env.num_segments)}:\n"
        f"  an agent that learns it never completes the loop, so this run may use its whole budget,\n"
        f"  {budget}{cap}.\n"
        f"  python -m dqn_patrol.optimum with this run's overrides prints the optimum and mu*(gamma)."
    )


def end_line(cfg: Config, metrics: dict[str, Any]) -> str:
    if "env_id" in metrics:
        best = metrics["best_score"]
        at = f" (best {best:.4g}, weights of env step {metrics['best_eval_env_step']})" if best is not None else ""
        return (
            f"{metrics['env_id']}{'' if cfg.algo == 'dqn' else f' ({cfg.algo})'} seed {metrics['seed']}: "
            f"final greedy score {metrics['final_score']:.4g} over {metrics['score_episodes']} episodes{at}; "
            f"{metrics['total_training_steps']} learning steps, {metrics['env_steps']} env steps, "
            f"{metrics['operation_time_s']:.1f} s, final loss {_loss(metrics['final_loss'])}"
        )
    done = "completed" if metrics["greedy_loop_completed"] else "did NOT complete"
    return (
        f"{metrics['variant']}{'' if cfg.algo == 'dqn' else f' ({cfg.algo})'} seed {metrics['seed']}: "
        f"greedy patrol {done} the loop; "
        f"{metrics['total_training_steps']} learning steps, {metrics['env_steps']} env steps, "
        f"{metrics['operation_time_s']:.1f} s, final loss {_loss(metrics['final_loss'])}"
    )


def _loss(x: float | None) -> str:
    """A loss for a line: 4 significant figures (metrics.json keeps every digit)."""
    return "none (no learning step)" if x is None else f"{x:.4g}"


def train(overrides: Sequence[str] = (), run_dir: str | Path | None = None, progress: bool = False) -> Result:
    """Train (or continue, or report) the run of ``overrides`` in ``run_dir`` (default: the CLI's run dir).

    >>> result = dqn_patrol.train(["variant=dqn", "train.max_env_steps=2000"], run_dir="outputs/quick")
    >>> result.metrics["greedy_loop_completed"], result.run_dir

    A bad override or map raises :class:`ConfigError` before any directory is made; a run dir another process
    writes, :class:`~dqn_patrol.run.lock.RunDirBusy`.
    """
    overrides = [*overrides, f"train.progress={str(progress).lower()}"]
    try:
        cfg, default = compose_run(overrides)
        path = Path(run_dir) if run_dir is not None else default
    except ConfigError:
        raise
    except Exception as err:  # Hydra and OmegaConf raise many types for a bad override
        raise ConfigError(describe_config_error(err)) from None
    check_run(cfg)
    claim_run_dir(cfg, path)  # nothing in the run dir is written before this (the lock is the run's)
    try:
        return _train_in(cfg, path)
    finally:
        from dqn_patrol.run.lock import release

        release(path)


def _train_in(cfg: Config, path: Path) -> Result:
    """:func:`train`'s run in ``path``, held by this process."""
    from dqn_patrol.run.loop import train as train_loop

    handler = logging.FileHandler(path / "train.log")  # what the CLI's train.log holds, also from here
    handler.setFormatter(logging.Formatter("[%(asctime)s] %(message)s"))
    handlers: list[logging.Handler] = [handler]
    if not logging.getLogger().handlers:  # logging not configured: the start and end lines and the warnings on
        console = logging.StreamHandler(sys.stderr)  # stderr, as the CLI shows them (configure logging to change it)
        console.setLevel(logging.INFO)
        console.setFormatter(logging.Formatter("%(message)s"))
        handlers.append(console)
    level = log.level
    for h in handlers:
        log.addHandler(h)
    log.setLevel(logging.INFO)
    try:
        log.info(start_line(cfg, path))
        note = budget_note(cfg)
        if note:
            log.warning(note)
        runs = train_loop(cfg, path)
        for metrics in runs:
            log.info(end_line(cfg, metrics))
    finally:
        for h in handlers:
            log.removeHandler(h)
            h.close()
        log.setLevel(level)
    k = cfg.train.num_seeds
    dirs = [path] if k == 1 else [path / f"seed{cfg.seed + j}" for j in range(k)]
    return Result(path, [Run(d, m) for d, m in zip(dirs, runs, strict=True)])
