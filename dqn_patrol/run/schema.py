"""What a checkpoint of a run may hold, from the run's own shapes, checked before any of it is used.

A checksum says a checkpoint is the file that was written; this says it is a state this run can take: every key,
every type, every tensor's shape and dtype, the replay memory no larger than its capacity, the loss curve no longer
than the budget allows. A crafted file with a valid checksum then fails in one line naming it, not in a traceback
halfway through a restore. The expected agent state is the one a fresh learner of the run's config gives, so the
schema follows the networks, the optimizers and NoisyNet as they are written.

The bounds on file sizes come from the same shapes: :func:`checkpoint_bound` is what a checkpoint of the run can
weigh at most, so a 20 GB sparse file is refused by its size before it is read.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dqn_patrol.config import Config, is_patrol
from dqn_patrol.run.checkpoint import CheckpointError, RunFileError, check_regular

METRICS_BYTES = 1 << 20  # metrics.json, failed.json: about 1 KB each
SLACK_BYTES = 1 << 20  # a checkpoint's header, config, counters and pickle framing
PICKLED_FLOAT = 9  # one loss in a pickled list
PICKLED_INT = 30  # one Python int (an RNG state's 128-bit words, a counter)


@dataclass(frozen=True)
class Rows:
    """A float32 array of at most ``n`` rows of ``width`` (the replay memory's filled rows)."""

    n: int
    width: int


@dataclass(frozen=True)
class Floats:
    """A list of at most ``n`` floats (a loss curve)."""

    n: int


@dataclass(frozen=True)
class Optional:
    """``spec`` or None."""

    spec: Any


@dataclass(frozen=True)
class Vector:
    """A 1-D array of ``dtype`` with at most ``n`` entries."""

    dtype: Any
    n: int


@dataclass(frozen=True)
class OneOf:
    """Any one of ``specs`` (a Gymnasium env's episode start: a reset seed, or np_random's state, or none yet)."""

    specs: tuple[Any, ...]


@dataclass(frozen=True)
class Scalars:
    """A dict of str keys to plain values (None, bool, int, float, str): metrics.json's content."""


def episode_cap(cfg: Config) -> int:
    """The most env steps of one episode: the patrol env's step cap, or a Gymnasium env's registered TimeLimit."""
    if is_patrol(cfg):
        return cfg.env.max_episode_steps
    from dqn_patrol.env.gym_rows import make_gym

    env = make_gym(cfg.env.id)
    env.close()
    cap = env.spec.max_episode_steps if env.spec is not None else None
    return cap or 2**40  # no TimeLimit: only the env-step budget bounds it


def env_steps_budget(cfg: Config) -> int:
    t = cfg.train
    episodes = t.max_episodes * episode_cap(cfg)
    return min(t.max_env_steps, episodes) if t.max_env_steps is not None else episodes


def learn_steps_budget(cfg: Config) -> int:
    """The most learning steps a run of ``cfg`` takes: every ``learn_every`` env steps, ``gradient_steps`` each."""
    a = cfg.agent
    return (env_steps_budget(cfg) // a.learn_every + 1) * a.gradient_steps


def _shapes(cfg: Config) -> tuple[int, int, int, int]:
    from dqn_patrol.env import PatrolRingEnv
    from dqn_patrol.run.loop import make_env

    env = make_env(cfg)
    h, w = env.pmap.grid.shape if isinstance(env, PatrolRingEnv) else (0, 0)  # a Gymnasium env keeps no grid
    return env.obs_dim, env.n_actions, h, w


def checkpoint_bound(cfg: Config) -> int:
    """The most bytes a checkpoint of ``cfg`` can hold: every seed's replay memory, networks and optimizer
    buffers (what the run allocates, :func:`dqn_patrol.run.memory.memory_needed`), env grids and loss curve."""
    from dqn_patrol.run.memory import memory_needed

    obs_dim, n_actions, h, w = _shapes(cfg)
    k = cfg.train.num_seeds
    per_seed = 2 * h * w + PICKLED_FLOAT * learn_steps_budget(cfg) + 16 * PICKLED_INT
    # a Gymnasium env's episode actions (int64) and the best evaluated weights (train.keep_best, float32)
    per_seed += 8 * env_steps_budget(cfg) * (h == 0)
    per_seed += 4 * sum(t.numel() for t in _agent_spec(cfg, obs_dim, n_actions)["eval_net"].values())
    return memory_needed(cfg, obs_dim, n_actions) + k * per_seed + SLACK_BYTES


def losses_bound(cfg: Config) -> int:
    return 4096 + 4 * learn_steps_budget(cfg)  # .npy's header, then float32


def events_bound(cfg: Config) -> int:
    """An event file: at most 12 points a learning step (the loss and mean Q, the episodes', the
    schedule's, the rate) and 3 a periodic evaluation, each well under 256 bytes."""
    evals = env_steps_budget(cfg) // cfg.train.eval_period + 1 if cfg.train.eval_period else 0
    return SLACK_BYTES + 12 * 256 * learn_steps_budget(cfg) + 3 * 256 * evals


def _rng_spec() -> dict[str, Any]:
    return dict(np.random.default_rng(0).bit_generator.state)


def _progress_spec(cfg: Config) -> dict[str, Any]:
    from dqn_patrol.run.record import empty_window

    number: Any = float
    return {
        "episode": int,
        "env_steps": int,
        "episode_return": number,
        "episode_length": int,
        "exploring_loops": int,
        "first_exploring_loop_learn_step": Optional(int),
        "first_greedy_loop_learn_step": Optional(int),
        "first_greedy_loop_env_step": Optional(int),
        "first_greedy_loop_time_s": Optional(number),
        "best_eval_score": Optional(number),
        "best_eval_env_step": Optional(int),
        "elapsed_s": number,
        "stop_reason": str,
        "losses": Floats(learn_steps_budget(cfg)),
        "window": empty_window(),
    }


_AGENT_SPECS: dict[str, dict[str, Any]] = {}  # by agent config and shapes: a batch's seeds share one


def _agent_spec(cfg: Config, obs_dim: int, n_actions: int) -> dict[str, Any]:
    """A fresh learner's state for the config: its keys, tensor shapes and dtypes are what a checkpoint's must be."""
    from dqn_patrol.dqn.learner import Learner

    key = json.dumps([asdict(cfg.agent), obs_dim, n_actions], sort_keys=True)
    if key not in _AGENT_SPECS:
        learner = Learner(cfg.agent, obs_dim, n_actions, [0], [np.random.default_rng(0)], "cpu")
        _AGENT_SPECS.clear()
        _AGENT_SPECS[key] = learner.agent_state(0)
    return _AGENT_SPECS[key]


def seed_spec(cfg: Config, *, finished: bool) -> dict[str, Any]:
    """What one seed's state in a checkpoint of ``cfg`` holds (``Training.seed_state``)."""
    from dqn_patrol.dqn.replay import row_width
    from dqn_patrol.run.loop import make_env

    env = make_env(cfg)
    a = cfg.agent
    replay = {
        "rows": Rows(a.memory_size, row_width(env.obs_dim)),
        "pos": int,
        "size": int,
        "rng": _rng_spec(),
        "priorities": Vector(np.float64, a.memory_size) if a.prioritized else None,
        "max_priority": float if a.prioritized else None,
    }
    env.reset()
    agent = _agent_spec(cfg, env.obs_dim, env.n_actions)
    return {
        "agent": agent,
        "explore_rng": _rng_spec(),
        "replay": None if finished else replay,
        "env": _env_spec(cfg, env),
        "progress": _progress_spec(cfg),
        "best": Optional(agent["eval_net"]),
    }


def _env_spec(cfg: Config, env: Any) -> Any:
    """The patrol env's state as a fresh env's; a Gymnasium env's: its episode's start and actions (GymSeedEnv)."""
    from dqn_patrol.env.gym_rows import GymSeedEnv

    if not isinstance(env, GymSeedEnv):
        return env.state_dict()
    start = OneOf((None, {"seed": int}, {"rng": _rng_spec()}))
    obs = np.zeros(env.obs_dim, dtype=np.float32)
    return {"env_id": str, "start": start, "actions": Vector(np.int64, env_steps_budget(cfg)), "obs": obs}


def mismatch(saved: Any, spec: Any, where: str) -> str | None:
    """Where ``saved`` first differs from ``spec`` (keys, types, shapes, dtypes, lengths), or None if it fits.

    The walk follows ``spec``, which is finite: however deep ``saved`` nests, it stops at the first difference."""
    if isinstance(spec, Optional):
        return None if saved is None else mismatch(saved, spec.spec, where)
    if isinstance(spec, OneOf):
        whys = [mismatch(saved, option, where) for option in spec.specs]
        return None if None in whys else whys[-1]
    if spec is None:
        return None if saved is None else f"{where} is {type(saved).__name__}, expected None"
    if isinstance(spec, dict):
        if not isinstance(saved, dict):
            return f"{where} is {type(saved).__name__}, expected a dict"
        if set(saved) != set(spec):
            extra, missing = sorted(map(str, set(saved) - set(spec))), sorted(map(str, set(spec) - set(saved)))
            return f"{where} has keys {extra} it should not" if extra else f"{where} lacks keys {missing}"
        for key, sub in spec.items():
            why = mismatch(saved[key], sub, f"{where}/{key}")
            if why:
                return why
        return None
    if isinstance(spec, list | tuple):
        if not isinstance(saved, list | tuple) or len(saved) != len(spec):
            return f"{where} is not a sequence of {len(spec)}"
        for i, (s, sub) in enumerate(zip(saved, spec, strict=True)):
            why = mismatch(s, sub, f"{where}/{i}")
            if why:
                return why
        return None
    if isinstance(spec, torch.Tensor):
        ok = isinstance(saved, torch.Tensor) and saved.dtype == spec.dtype and saved.shape == spec.shape
        return None if ok else f"{where} is not a {spec.dtype} tensor of shape {tuple(spec.shape)}"
    if isinstance(spec, np.ndarray):
        ok = isinstance(saved, np.ndarray) and saved.dtype == spec.dtype and saved.shape == spec.shape
        return None if ok else f"{where} is not a {spec.dtype} array of shape {spec.shape}"
    if isinstance(spec, Rows):
        ok = isinstance(saved, np.ndarray) and saved.dtype == np.float32 and saved.ndim == 2
        ok = ok and saved.shape[0] <= spec.n and saved.shape[1] == spec.width
        return None if ok else f"{where} is not a float32 array of at most {spec.n} rows of {spec.width}"
    if isinstance(spec, Vector):
        ok = isinstance(saved, np.ndarray) and saved.dtype == spec.dtype and saved.ndim == 1 and len(saved) <= spec.n
        return None if ok else f"{where} is not a 1-D {np.dtype(spec.dtype)} array of at most {spec.n}"
    if isinstance(spec, Floats):
        ok = isinstance(saved, list) and len(saved) <= spec.n and all(type(x) is float for x in saved)
        return None if ok else f"{where} is not a list of at most {spec.n} floats"
    if isinstance(spec, Scalars):
        ok = isinstance(saved, dict) and all(
            isinstance(k, str) and (v is None or isinstance(v, bool | int | float | str)) for k, v in saved.items()
        )
        return None if ok else f"{where} is not a dict of plain values"
    kind = spec if isinstance(spec, type) else type(spec)
    if kind is float:
        ok = isinstance(saved, int | float) and not isinstance(saved, bool)
    elif kind is int:
        ok = isinstance(saved, int) and not isinstance(saved, bool)
    else:
        ok = type(saved) is kind
    return None if ok else f"{where} is {type(saved).__name__}, expected {kind.__name__}"


def check_state(state: dict[str, Any], cfg: Config, path: Path) -> None:
    """Raise :class:`CheckpointError` naming ``path`` unless ``state`` is a checkpoint ``cfg``'s run could write:
    a finished one holds seed ``cfg.seed`` alone, a batch's some of ``cfg.seed``.. ``+ train.num_seeds - 1``."""
    finished = state.get("finished")
    if type(finished) is not bool:
        raise CheckpointError(f"checkpoint {path} does not hold a dqn_patrol state (finished is not true or false)")
    top: dict[str, Any] = {"format": int, "config": dict, "identity": {"map": str, "code": str}, "finished": bool}
    top |= {"metrics": Scalars(), "seeds": dict} if finished else {"env_steps": int, "seeds": dict}
    why = mismatch({k: v if k != "config" or not isinstance(v, dict) else {} for k, v in state.items()}, top, "")
    if why is None:
        spec = seed_spec(cfg, finished=finished)
        first, k = cfg.seed, cfg.train.num_seeds
        allowed = {str(first)} if finished else {str(s) for s in range(first, first + k)}
        held = state["seeds"]
        if not held or not set(held) <= allowed:
            expected = f"seed {first}" if finished else f"some of seeds {first}..{first + k - 1}"
            why = f"/seeds holds {sorted(map(str, held))}, expected {expected}"
        for seed, sub in held.items():
            why = why or mismatch(sub, spec, f"/seeds/{seed}")
            if why is None:
                replay = sub["replay"]
                if replay is not None and not (
                    replay["size"] == len(replay["rows"]) and 0 <= replay["pos"] < cfg.agent.memory_size
                ):
                    why = f"/seeds/{seed}/replay's size and write position do not fit its rows"
    if why:
        raise CheckpointError(
            f"checkpoint {path} does not fit this run's state ({why.lstrip('/')}); it was not written by this run: "
            "delete it to train again"
        )


def check_run_files(cfg: Config, run_dir: Path) -> None:
    """Every file the run will read or append to in ``run_dir`` (and its seed dirs) is a regular file within the
    run's bounds, or absent; :class:`RunFileError` naming the first that is not. Checked before anything is read,
    so a FIFO never blocks and a link to a device is never opened."""
    from dqn_patrol.run.record import EVENTS, LEGACY_EVENTS_DIR, LOSSES, METRICS, events_dir
    from dqn_patrol.run.resume import CHECKPOINT
    from dqn_patrol.run.session import FAILED

    k = cfg.train.num_seeds
    dirs = [run_dir] if k == 1 else [run_dir, *(run_dir / f"seed{cfg.seed + j}" for j in range(k))]
    ckpt = checkpoint_bound(cfg)
    bounds = {CHECKPOINT: ckpt, METRICS: METRICS_BYTES, FAILED: METRICS_BYTES, LOSSES: losses_bound(cfg)}
    for d in dirs:
        if d.exists() and not d.is_dir():
            raise RunFileError(f"{d} is a file where the run keeps a dir: remove it (or use a new run dir)")
        for name, bound in bounds.items():
            if (d / name).exists() or (d / name).is_symlink():
                check_regular(d / name, bound, name)
        log = d / "train.log"
        if log.exists() or log.is_symlink():
            check_regular(log, None, "log")
        for sub in (LEGACY_EVENTS_DIR, ".hydra"):
            if (d / sub).exists() and not (d / sub).is_dir():
                raise RunFileError(f"{d / sub} is a file where the run keeps a dir: remove it (or use a new run dir)")
            if sub == ".hydra" and (d / sub).is_dir():
                for path in (d / sub).iterdir():
                    check_regular(path, METRICS_BYTES, f"{sub}/ file")
        for path in events_dir(d).glob(EVENTS) if d.is_dir() else ():
            check_regular(path, events_bound(cfg), "event file")
