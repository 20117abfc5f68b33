"""One Stable-Baselines3 DQN run on the patrol task, measured as the project measures its own runs.

``python -m experiments.peer_sb3 --seed S --out FILE OVERRIDES...`` composes the project's config of OVERRIDES
(``python -m dqn_patrol.train``'s, e.g. ``mu=0 agent.loss=huber agent.max_grad_norm=10
train.max_env_steps=100000``), trains SB3's DQN with the closest settings (:func:`sb3_kwargs`) on the project's
env for ``train.max_env_steps`` env steps, and writes a JSON of what ``metrics.json`` holds for a project run:
the env step of the first greedy loop (the project's :func:`dqn_patrol.patrol.greedy_patrol`, run with SB3's
Q network at the moments the project checks) and the final greedy patrol. stable-baselines3 is the optional
``bench`` extra; it is imported only here, when a run starts.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.config import Config, ConfigError

# The agent.* keys whose project defaults SB3's DQN has no counterpart for: a run is refused unless they stay so.
UNMAPPED = {
    "double": False,
    "dueling": False,
    "n_step": 1,
    "prioritized": False,
    "tau": None,
    "distributional": "none",
    "noisy": False,
    "optimizer": "rmsprop",
    "rmsprop_init": 0.0,
    "init": "torch",
    "loss": "huber",
    "huber_delta": 1.0,
    "mask_terminal": True,
    "exploration_fraction": None,
    "target_update_env_steps": None,
    "gradient_steps": 1,
}


def check_mappable(cfg: Config) -> None:
    """Raise ConfigError (one line) for an agent setting SB3's DQN cannot take as the project means it."""
    for key, want in UNMAPPED.items():
        got = getattr(cfg.agent, key)
        if got != want:
            raise ConfigError(f"agent.{key}={got}: SB3's DQN side needs agent.{key}={want}")
    if cfg.agent.max_grad_norm is None:
        raise ConfigError("agent.max_grad_norm=null: SB3's DQN always clips; set a norm (SB3's default is 10)")
    if cfg.train.max_env_steps is None:
        raise ConfigError("train.max_env_steps=null: SB3's side needs an env-step budget")
    if cfg.variant.mu_switch_step is not None:
        raise ConfigError(f"variant.mu_switch_step={cfg.variant.mu_switch_step}: SB3's side takes a constant mu only")


def sb3_kwargs(cfg: Config, seed: int) -> dict[str, Any]:
    """SB3 ``DQN(...)`` keyword arguments with the meaning of the project's ``cfg.agent`` (after check_mappable).

    The project's RMSprop (dqn_patrol.dqn.optim) is torch.optim.RMSprop's update with alpha 0.9, eps 1e-8 and a
    zero start, so SB3 gets that class with those arguments. SB3 counts its target period in env steps and its
    epsilon as the probability of a random action; a constant schedule is initial = final.
    """
    import torch

    from dqn_patrol.dqn.optim import RMSprop

    a = cfg.agent
    random_action = 1.0 - a.epsilon_greedy  # Table 1's 0.9 is P(greedy)
    return {
        "learning_rate": a.lr,
        "gamma": a.gamma,
        "batch_size": a.batch_size,
        "buffer_size": a.memory_size,
        "learning_starts": a.learn_start,
        "train_freq": (a.learn_every, "step"),
        "gradient_steps": a.gradient_steps,
        "target_update_interval": a.replace_target_iter * a.learn_every,
        "exploration_initial_eps": random_action,
        "exploration_final_eps": random_action,
        "max_grad_norm": a.max_grad_norm,
        "policy_kwargs": {
            "net_arch": list(a.hidden),
            "activation_fn": torch.nn.ReLU,
            "optimizer_class": torch.optim.RMSprop,
            "optimizer_kwargs": {"alpha": RMSprop.alpha, "eps": RMSprop.eps},
        },
        "device": "cpu",
        "verbose": 0,
        "seed": seed,
    }


def greedy_checks(cfg: Config) -> Any:
    """An SB3 callback that runs the project's greedy patrol with SB3's Q network where the project's loop does:
    at an episode's end every ``train.eval_every`` episodes, and at the end of one that completed the loop,
    once a learning step has been taken, until the first patrol that completes the loop.

    The project learns inside the env step, before its check; SB3 learns after the rollout of ``learn_every``
    steps that ends on that step. A check due on a learning step therefore waits for SB3's learning step (the
    next rollout's start, or the end of training), so both check the network of the same learning step.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from dqn_patrol.patrol import greedy_patrol
    from dqn_patrol.run.loop import make_patrol_env

    a, t = cfg.agent, cfg.train

    class GreedyChecks(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.eval_env = make_patrol_env(cfg)  # greedy patrols run here, never disturbing the training curriculum
            self.episodes = 0
            self.checks = 0
            self.first_env_step: int | None = None
            self.first_learn_step: int | None = None
            self.pending: int | None = None  # the env step of a check waiting for SB3's learning step

        def policy(self, obs: np.ndarray) -> int:
            policy: Any = self.model.policy  # a DQNPolicy: its q_net is the online network
            with torch.no_grad():
                q = policy.q_net(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
            return int(q.argmax(dim=1).item())

        def patrol(self) -> Any:
            return greedy_patrol(self.eval_env, self.policy)

        def _check(self, env_step: int) -> None:
            if self.first_env_step is not None or self.model._n_updates == 0:
                return
            self.checks += 1
            if self.patrol().completed:
                self.first_env_step, self.first_learn_step = env_step, int(self.model._n_updates)

        def _on_step(self) -> bool:
            if not self.locals["dones"][0]:
                return True
            self.episodes += 1
            loop = bool(self.locals["infos"][0]["loop_completed"])
            if loop or self.episodes % t.eval_every == 0:
                step = self.num_timesteps
                if step > a.learn_start and step % a.learn_every == 0:
                    self.pending = step
                else:
                    self._check(step)
            return True

        def _flush(self) -> None:
            if self.pending is not None:
                step, self.pending = self.pending, None
                self._check(step)

        def _on_rollout_start(self) -> None:
            self._flush()

        def _on_training_end(self) -> None:
            self._flush()

    return GreedyChecks()


def run(cfg: Config, seed: int) -> dict[str, Any]:
    """Train SB3's DQN on ``cfg``'s env for ``train.max_env_steps`` env steps with seed ``seed``; its results."""
    check_mappable(cfg)
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    from dqn_patrol.run.loop import make_patrol_env

    torch.set_num_threads(1)  # as the project's loop
    budget = int(cfg.train.max_env_steps)  # type: ignore[arg-type]
    model = DQN("MlpPolicy", make_patrol_env(cfg), **sb3_kwargs(cfg, seed))
    model.set_logger(Logger(folder=None, output_formats=[]))  # records nothing, creates no directory
    checks = greedy_checks(cfg)
    started = time.perf_counter()
    model.learn(total_timesteps=budget, callback=checks)
    wall = time.perf_counter() - started
    final = checks.patrol()
    return {
        "side": "sb3",
        "seed": seed,
        "budget_env_steps": budget,
        "env_steps": int(model.num_timesteps),
        "learning_steps": int(model._n_updates),
        "episodes": checks.episodes,
        "greedy_checks": checks.checks,
        "first_greedy_loop_env_step": checks.first_env_step,
        "first_greedy_loop_learn_step": checks.first_learn_step,
        "final_greedy_completed": bool(final.completed),
        "final_greedy_segments": int(final.segments_reached),
        "final_greedy_end": final.reason,
        "wall_s": wall,
        "version": f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}",
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.peer_sb3", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True, help="the run's JSON (written last, atomically)")
    parser.add_argument("overrides", nargs="*", help="python -m dqn_patrol.train's overrides")
    args = parser.parse_args(argv)
    from dqn_patrol.config import compose_run, validate

    try:
        cfg, _ = compose_run([*args.overrides, f"seed={args.seed}"])
        validate(cfg)
        check_mappable(cfg)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    result = run(cfg, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
