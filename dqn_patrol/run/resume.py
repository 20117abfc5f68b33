"""Which run a run dir holds: its checkpoint's format, config and identity, checked before it is resumed."""

from __future__ import annotations

import functools
import hashlib
import logging
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from dqn_patrol.config import Config, ConfigError, is_patrol
from dqn_patrol.run.checkpoint import CheckpointError, load_checkpoint

CHECKPOINT = "checkpoint.pt"
# 3: one loop for K seeds; a checkpoint holds {seed: state}, the replay rows with their flags and priorities.
# 4: the counters say whose loops they count (exploring_loops); a constant mu is a variant of its own.
# 5: one learner's state for either path: parameters, Target_net and optimizer buffers by part name, NoisyNet noise.
# 6: any Gymnasium env (a seed's env state is its episode's start and actions); the best evaluated weights.
CHECKPOINT_FORMAT = 6
# How a run is shown and how often it is saved, not what it computes (device does change it: the learner).
RESUME_FREE_KEYS = ("train.progress", "train.checkpoint_every", "train.checkpoint_every_s")


BUDGET_KEYS = ("train.max_env_steps=", "train.max_episodes=", "train.stop_on_loop=")


def config_dict(cfg: Config) -> dict[str, Any]:
    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)  # type: ignore[return-value]


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


# A constant mu=X is folded into the variant (config.settle): the variant's keys decide, mu only repeats them.
FOLDED_KEYS = ("mu",)


def config_mismatch(saved: dict[str, Any], current: dict[str, Any]) -> str | None:
    a, b = _flat(saved), _flat(current)
    for key in sorted(set(a) | set(b)):
        if key not in RESUME_FREE_KEYS + FOLDED_KEYS and a.get(key) != b.get(key):
            return f"{key}={b.get(key)} (the checkpoint has {a.get(key)})"
    return None


@functools.cache
def code_digest() -> str:
    """SHA-256 of the package's sources, as this process imported them (computed once)."""
    package = Path(__file__).resolve().parent.parent
    code = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        code.update(source.relative_to(package).as_posix().encode() + b"\0" + source.read_bytes())
    return code.hexdigest()


def identity(cfg: Config) -> dict[str, str]:
    """What defines a run beyond its config values: the map file's contents (on another env, the Gymnasium
    version that defines it) and the code's (SHA-256 each)."""
    if not is_patrol(cfg):
        import gymnasium

        return {"map": f"gymnasium {gymnasium.__version__}: {cfg.env.id}", "code": code_digest()}
    map_path = Path(cfg.env.map)
    map_digest = hashlib.sha256(map_path.read_bytes()).hexdigest() if map_path.is_file() else cfg.env.map
    return {"map": map_digest, "code": code_digest()}


def check_identity(saved: dict[str, str] | None, cfg: Config, path: Path) -> None:
    """Refuse a run dir whose map file changed since it was written; warn where the code did."""
    now = identity(cfg)
    saved = saved if isinstance(saved, dict) else {}
    if saved.get("map") != now["map"] and not is_patrol(cfg):
        trained = str(saved.get("map"))
        if not trained.endswith(f": {cfg.env.id}"):
            raise ConfigError(f"env.id={cfg.env.id}: {path} was trained on {trained}; use a new run dir")
        # another Gymnasium version: a resume still replays the episode and refuses an env that moved
        logging.getLogger(__name__).warning(
            f"warning: {path} was trained with {trained.split(':')[0]}, this is "
            f"{now['map'].split(':')[0]}; its numbers may not be this version's"
        )
        saved = {**saved, "map": now["map"]}
    if saved.get("map") != now["map"]:
        raise ConfigError(
            f"env.map={cfg.env.map}: the map differs from the one {path} was trained on (edited in place?); "
            "use a new run dir"
        )
    if saved.get("code") != now["code"]:
        logging.getLogger(__name__).warning(
            f"warning: {path} was written by other dqn_patrol code (the package's sources changed since); "
            "its numbers may not be this code's"
        )


def read_checkpoint(path: Path, cfg: Config, run_dir: Path) -> dict[str, Any]:
    """A checkpoint of this version written for ``cfg``, or a one-line error naming what is wrong: a regular
    file no larger than the run's shapes allow, its checksum, its format, its config and map, then its content
    against the run's schema (:mod:`dqn_patrol.run.schema`)."""
    from dqn_patrol.run.schema import check_state, checkpoint_bound

    state = load_checkpoint(path, checkpoint_bound(cfg))
    if state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} has format {state.get('format')}, expected {CHECKPOINT_FORMAT}: it was written "
            "by another version of dqn_patrol; delete its run dir (or use a new one) to train again"
        )
    if not isinstance(state.get("config"), dict):
        raise CheckpointError(f"checkpoint {path} holds no config: it was not written by dqn_patrol")
    mismatch = config_mismatch(state["config"], config_dict(cfg))
    if mismatch and state.get("finished") and mismatch.startswith(BUDGET_KEYS):
        raise ConfigError(
            f"{mismatch}: {run_dir} holds a finished run, which cannot go on with another budget (a finished "
            "run keeps no replay memory, and the same seed with the larger budget from the start is the same run "
            "until the old budget ends); train it with the new budget in a new run dir"
        )
    if mismatch:
        raise ConfigError(f"{mismatch}: {run_dir} holds a run with another config; use a new run dir")
    if not isinstance(state.get("seeds"), dict):
        raise CheckpointError(f"checkpoint {path} does not hold a complete training state (no seeds)")
    if not isinstance(state.get("identity"), dict):
        raise CheckpointError(f"checkpoint {path} does not say what it was trained on (no identity); delete it")
    check_identity(state["identity"], cfg, path)
    check_state(state, cfg, path)
    return state
