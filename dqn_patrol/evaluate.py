"""``python -m dqn_patrol.evaluate RUN_DIR``: the trained policy's patrol round the loop, and Figure 9.

Loads Eval_net from a run's checkpoint and drives it from S through every segment (the testing stage of section
4.3): one greedy patrol by default, or ``--episodes N`` patrols with ``--epsilon`` random actions, reporting the
completion rate and the mean return; draws ``route.png`` (obstacles black, cells blocked by the target-point
function blue, targets yellow, the path red) and, with ``--gif``, ``patrol.gif``.

A run on a Gymnasium env: ``--episodes N`` greedy episodes (the run's own scoring episodes: N = its
``train.score_episodes`` gives its ``final_score``), their mean return with a 95% bootstrap interval;
``--best`` the best evaluated weights (train.keep_best); ``--gif`` the first episode where the env renders.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from omegaconf import OmegaConf

from dqn_patrol.config import Config, ConfigError, is_patrol
from dqn_patrol.dqn.learner import Learner
from dqn_patrol.patrol import greedy_patrol
from dqn_patrol.render import draw_route
from dqn_patrol.run.checkpoint import CheckpointError, load_checkpoint


@dataclass
class Policy:
    """A trained Eval_net as a policy: ``act(obs)`` is argmax_a Q(obs, a; theta) (noisy layers at their means), as
    the run's own greedy patrols compute it; ``env`` a fresh env of its run. ``env_steps`` is None for a finished
    run, else the env step of the unfinished run's checkpoint it was taken from."""

    config: Config
    env: Any  # PatrolRingEnv, or a Gymnasium env's GymSeedEnv
    learner: Learner  # one agent (K = 1)
    env_steps: int | None = None

    def __post_init__(self) -> None:
        self.act = self.learner.policy(0)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q(obs, a) for every action (C51: the mean of each action's distribution), by the torch parts."""
        return self.learner.q(obs[None, None], noisy=False)[0, 0].cpu().numpy()

    def __call__(self, obs: np.ndarray) -> int:
        return self.act(obs)


def check_device(device: str) -> None:
    """``device``: cpu, or cuda[:N] where this machine has that GPU; :class:`ConfigError` in one line else."""
    import torch

    index = device.removeprefix("cuda").removeprefix(":")
    if device != "cpu" and not (device == "cuda" or (device.startswith("cuda:") and index.isdigit())):
        raise ConfigError(f"device={device}: allowed cpu, cuda, cuda:N")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={device}: CUDA is not available here; use device=cpu")
    if index.isdigit() and int(index) >= torch.cuda.device_count():
        raise ConfigError(f"device={device}: this machine has {torch.cuda.device_count()} CUDA devices")


def load_policy(path: str | Path, device: str = "cpu", unfinished: bool = False, best: bool = False) -> Policy:
    """The greedy policy of a finished run directory (or of a ``checkpoint.pt``), checked as a resume checks it:
    a regular file within the run's bounds, its checksum, format, content and map (a map file edited since the run
    was trained is refused). An unfinished run's checkpoint is refused unless ``unfinished``; ``best``: the best
    evaluated weights (train.keep_best) instead of the final ones."""
    from dqn_patrol.run.checkpoint import check_regular
    from dqn_patrol.run.loop import make_env
    from dqn_patrol.run.resume import CHECKPOINT, CHECKPOINT_FORMAT, check_identity
    from dqn_patrol.run.schema import check_state, checkpoint_bound

    check_device(device)
    path = Path(path)
    ckpt = path / CHECKPOINT if path.is_dir() else path
    seed_dirs = sorted(p.name for p in path.glob("seed*") if (p / CHECKPOINT).is_file()) if path.is_dir() else []
    if not ckpt.exists() or (seed_dirs and not unfinished and not _finished(ckpt)):
        hint = f"; it holds a batch of seeds: evaluate one of {path}/{{{','.join(seed_dirs)}}}" if seed_dirs else ""
        raise CheckpointError(f"{path}: no finished run's checkpoint found (expected {CHECKPOINT}){hint}")
    state = load_checkpoint(ckpt)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {ckpt} has format {state.get('format')}, expected {CHECKPOINT_FORMAT}: it was written by "
            "another version of dqn_patrol"
        )
    try:
        cfg: Config = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(Config), state["config"]))  # type: ignore[assignment]
    except Exception as err:  # omegaconf raises several types for a config that does not fit the schema
        raise CheckpointError(f"checkpoint {ckpt}: its config does not fit this version ({err})") from None
    check_regular(ckpt, checkpoint_bound(cfg), "checkpoint")  # what its own config allows
    check_state(state, cfg, ckpt)
    check_identity(state.get("identity"), cfg, ckpt)
    env_steps = None
    if not state["finished"]:
        env_steps = int(state["env_steps"])
        if not unfinished:
            raise CheckpointError(
                f"{ckpt} holds a run still training (saved at env step {env_steps}), not a finished one: run its "
                "command again to finish it, or evaluate this policy as it is with --unfinished (unfinished=True)"
            )
        seed = cfg.seed if str(cfg.seed) in state["seeds"] else int(min(state["seeds"], key=int))
        cfg = dataclasses.replace(cfg, seed=seed)
    cfg.device = device
    env = make_env(cfg)
    learner = Learner(cfg.agent, env.obs_dim, env.n_actions, [cfg.seed], [np.random.default_rng(0)], device)
    try:
        seed_state = state["seeds"][str(cfg.seed)]
        learner.load_agent_state(0, seed_state["agent"])
        if best and seed_state.get("best") is None:
            raise CheckpointError(f"{ckpt}: no best weights (train with train.eval_period=N train.keep_best=true)")
        if best:
            learner.set_weights(0, seed_state["best"])
    except (KeyError, RuntimeError, TypeError, ValueError) as err:  # e.g. a network of another shape
        raise CheckpointError(f"checkpoint {ckpt}: its network does not fit this config ({err})") from None
    return Policy(cfg, env, learner, env_steps)


def _finished(ckpt: Path) -> bool:
    return ckpt.is_file() and bool(load_checkpoint(ckpt).get("finished"))


def evaluate(
    path: str | Path,
    episodes: int = 1,
    epsilon: float = 0.0,
    seed: int = 0,
    out: Path | None = None,
    gif: bool = False,
    device: str = "cpu",
    best: bool = False,
    unfinished: bool = False,
) -> dict[str, Any]:
    """Patrol ``episodes`` times from S; the completion rate (with its exact 95% interval) and the mean return.

    With ``epsilon=0`` (the testing stage of section 4.3) the policy and the env are deterministic, so every
    episode is the same greedy patrol; ``epsilon > 0`` (e.g. 0.05) samples ``episodes`` different ones, seeded by
    ``seed``. The first episode is drawn into ``route.png`` (and ``patrol.gif`` with ``gif=True``). A run still
    training is refused unless ``unfinished``; its summary then says the env step it was saved at.
    """
    from dqn_patrol.analysis.stats import clopper_pearson

    if episodes < 1:
        raise ConfigError(f"episodes={episodes}: must be >= 1")
    if not (0.0 <= epsilon <= 1.0):
        raise ConfigError(f"epsilon={epsilon}: must be in [0, 1] (the probability of a random action)")
    if not (isinstance(seed, int) and 0 <= seed < 2**32):
        raise ConfigError(f"seed={seed}: must be an integer in 0..{2**32 - 1} (it seeds the random actions)")
    if out is not None and not Path(out).parent.is_dir():
        raise ConfigError(f"out={out}: its directory {Path(out).parent} does not exist; create it first")
    path = Path(path)
    policy = load_policy(path, device, unfinished, best)
    cfg, env = policy.config, policy.env
    if not is_patrol(cfg):
        if epsilon:
            raise ConfigError(f"epsilon={epsilon}: a Gymnasium env's run is evaluated greedily (epsilon 0)")
        played = _evaluate_gym(policy, episodes, out or (path if path.is_dir() else path.parent) / "episode.gif", gif)
        if policy.env_steps is not None:
            played |= {"seed": cfg.seed, "unfinished_at_env_step": policy.env_steps}
        return played
    rng = np.random.default_rng(seed)
    # The first patrol is recorded for the GIF; with epsilon = 0 every patrol is that one (nothing is random).
    first = greedy_patrol(env, policy.act, record=gif, epsilon=epsilon, rng=rng)
    results = [first, *(greedy_patrol(env, policy.act, epsilon=epsilon, rng=rng) for _ in range(episodes - 1))]
    out = out or (path if path.is_dir() else path.parent) / "route.png"
    title = f"{cfg.variant.name} (mu={cfg.variant.mu:g}) seed {cfg.seed}"
    draw_route(env, first, out, title=f"{title}:")
    summary: dict[str, Any] = {}
    if policy.env_steps is not None:
        summary["unfinished_at_env_step"] = policy.env_steps
        summary["seed"] = cfg.seed
    if gif:
        from dqn_patrol.render import write_gif

        gif_path = out.with_name("patrol.gif")
        write_gif(env, first.frames, gif_path, title=title)
        summary["patrol_gif"] = str(gif_path)
    completed = sum(r.completed for r in results)
    low, high = clopper_pearson(completed, episodes)
    return {
        "episodes": episodes,
        "epsilon": epsilon,
        "completion_rate": completed / episodes,
        "completion_rate_ci95": [round(low, 4), round(high, 4)],
        "mean_return": float(np.mean([r.ret for r in results])),
        "mean_path_length": float(np.mean([r.steps for r in results])),
        "greedy_loop_completed": first.completed,
        "path_length": first.steps,
        "collisions": first.collisions,
        "segments_reached": first.segments_reached,
        "segments": env.num_segments,
        "end": first.reason,
        "route_png": str(out),
        **summary,
    }


def _evaluate_gym(policy: Policy, episodes: int, gif_path: Path, gif: bool) -> dict[str, Any]:
    """``episodes`` greedy episodes of a Gymnasium env's run, from its scoring episodes' reset seeds."""
    from dqn_patrol.analysis.stats import bootstrap_mean
    from dqn_patrol.env.gym_rows import EvalPool
    from dqn_patrol.run.evaluation import SCORE_SEED

    cfg = policy.config
    returns = EvalPool(cfg.env.id).run(policy.learner.act(0), episodes, first=SCORE_SEED)
    mean, ci = bootstrap_mean(returns.tolist())
    summary: dict[str, Any] = {
        "env_id": cfg.env.id,
        "episodes": episodes,
        "mean_return": mean,
        "mean_return_ci95": [round(ci[0], 4), round(ci[1], 4)] if ci else None,
        "std_return": float(returns.std()),
        "min_return": float(returns.min()),
        "max_return": float(returns.max()),
    }
    if gif:
        from dqn_patrol.render import write_episode_gif

        write_episode_gif(cfg.env.id, policy.learner.act(0), SCORE_SEED, gif_path)
        summary["episode_gif"] = str(gif_path)
    return summary


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's usage and error lines, as one
        print(f"error: {message} (python -m dqn_patrol.evaluate --help)", file=sys.stderr)
        sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    from dqn_patrol.api import quiet_print
    from dqn_patrol.env.errors import SettingError

    parser = _Parser(prog="python -m dqn_patrol.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("path", type=Path, help="a run directory or a checkpoint.pt")
    parser.add_argument("--episodes", type=int, default=1, help="patrols from S (default 1)")
    parser.add_argument("--epsilon", type=float, default=0.0, help="random-action probability (default 0: greedy)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the random actions")
    parser.add_argument("--out", type=Path, default=None, help="the route figure (a Gymnasium run: the --gif file)")
    parser.add_argument("--gif", action="store_true", help="also write patrol.gif, the patrol step by step")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--unfinished", action="store_true", help="evaluate a run still training, as saved")
    parser.add_argument("--best", action="store_true", help="the best evaluated weights (train.keep_best=true)")
    try:
        args = parser.parse_args(argv)
        summary = evaluate(
            args.path,
            args.episodes,
            args.epsilon,
            args.seed,
            args.out,
            args.gif,
            args.device,
            args.best,
            args.unfinished,
        )
    except (CheckpointError, SettingError) as err:  # ConfigError and MapError are SettingErrors
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:  # the machine's: a figure that cannot be written
        print(f"error: {err.filename}: {err.strerror}" if err.filename else f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted: nothing was evaluated", file=sys.stderr)
        sys.exit(130)
    if "unfinished_at_env_step" in summary:
        print(
            f"note: seed {summary['seed']} of an unfinished run, as saved at env step "
            f"{summary['unfinished_at_env_step']}",
            file=sys.stderr,
        )
    quiet_print(json.dumps(summary, indent=2))


class _CallableModule(types.ModuleType):
    """``dqn_patrol.evaluate(run_dir, ...)`` calls :func:`evaluate` even once this module is imported by name."""

    def __call__(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        return evaluate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    main()
