"""``python -m dqn_patrol.evaluate RUN_DIR|CHECKPOINT``: a greedy patrol round the loop, and Figure 9.

Loads the trained Eval_net from a run's checkpoint, drives the greedy policy from S through every segment
(the testing stage of section 4.3), prints a summary and draws ``route.png``: the grid, the obstacles in black,
the cells blocked by the target-point function in blue (as in Figure 9), the targets in yellow and the path.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from dqn_patrol.config import Config, ConfigError
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.maps import MapError
from dqn_patrol.patrol import PatrolResult, greedy_patrol
from dqn_patrol.run.checkpoint import CheckpointError, load_checkpoint


def load_policy(path: Path, device: str = "cpu") -> tuple[Config, PatrolRingEnv, Callable[[np.ndarray], int]]:
    """The config, a fresh env and the greedy policy of a run directory or checkpoint file."""
    from dqn_patrol.run.loop import make_env, make_network
    from dqn_patrol.run.resume import CHECKPOINT

    ckpt = path / CHECKPOINT if path.is_dir() else path
    seed_dirs = sorted(p.name for p in path.glob("seed*") if (p / CHECKPOINT).is_file()) if path.is_dir() else []
    if not ckpt.is_file() or (seed_dirs and not _finished(ckpt)):
        hint = f"; it holds a batch of seeds: evaluate one of {path}/{{{','.join(seed_dirs)}}}" if seed_dirs else ""
        raise CheckpointError(f"{path}: no finished run's checkpoint found (expected {CHECKPOINT}){hint}")
    state = load_checkpoint(ckpt)
    try:
        cfg: Config = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(Config), state["config"]))  # type: ignore[assignment]
    except Exception as err:  # omegaconf raises several types for a config that does not fit the schema
        raise CheckpointError(f"checkpoint {ckpt}: its config does not fit this version ({err})") from None
    cfg.device = device
    env = make_env(cfg)
    net = make_network(cfg, env).to(device)
    try:
        net.load_state_dict(state["seeds"][str(cfg.seed)]["agent"]["eval_net"])
    except (KeyError, RuntimeError, TypeError) as err:  # e.g. a network of another shape, from an older version
        raise CheckpointError(f"checkpoint {ckpt}: its network does not fit this config ({err})") from None

    def policy(obs: np.ndarray) -> int:
        """a = argmax_a Q(s, a; theta)."""
        with torch.no_grad():
            return int(net(torch.from_numpy(obs).to(device)[None]).argmax(dim=1).item())

    return cfg, env, policy


def _finished(ckpt: Path) -> bool:
    return ckpt.is_file() and bool(load_checkpoint(ckpt).get("finished"))


def draw_route(env: PatrolRingEnv, result: PatrolResult, out: Path, title: str = "") -> None:
    """Figure 9: obstacles black, blocked cells blue, targets yellow, start red, the path as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = env.pmap.grid
    img = np.ones((*grid.shape, 3))
    img[grid == 1] = 0.0
    for r, c in result.blocked:
        img[r, c] = (0.15, 0.35, 0.9)
    h, w = grid.shape
    fig, ax = plt.subplots(figsize=(max(4.0, w / 5), max(4.0, h / 5)))
    ax.imshow(img, interpolation="nearest")
    targets = [env.route.cells[t] for t in env.route.targets]
    ax.scatter([c for _, c in targets], [r for r, _ in targets], s=60, c="gold", edgecolors="k", zorder=3)
    path = np.array(result.path)
    ax.plot(path[:, 1], path[:, 0], "-", color="tab:red", lw=2, zorder=4)
    ax.scatter([env.pmap.start[1]], [env.pmap.start[0]], s=90, c="red", edgecolors="k", zorder=5)
    ax.set_xticks(np.arange(-0.5, w, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, h, 1), minor=True)
    ax.grid(which="minor", color="0.85", lw=0.4)
    ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)
    verdict = "loop completed" if result.completed else f"stopped: {result.reason}"
    ax.set_title(f"{title} {verdict}, {result.steps} steps".strip())
    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)


def evaluate(path: Path, out: Path | None = None, device: str = "cpu") -> dict[str, Any]:
    cfg, env, policy = load_policy(path, device)
    result = greedy_patrol(env, policy)
    out = out or (path if path.is_dir() else path.parent) / "route.png"
    draw_route(env, result, out, title=f"{cfg.variant.name} (mu={cfg.mu:g}) seed {cfg.seed}:")
    return {
        "loop_completed": result.completed,
        "path_length": result.steps,
        "collisions": result.collisions,
        "segments_reached": result.segments_reached,
        "segments": env.num_segments,
        "end": result.reason,
        "route_png": str(out),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("path", type=Path, help="a run directory or a checkpoint.pt")
    parser.add_argument("--out", type=Path, default=None, help="where to write the route figure")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        summary = evaluate(args.path, args.out, args.device)
    except (CheckpointError, ConfigError, MapError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
