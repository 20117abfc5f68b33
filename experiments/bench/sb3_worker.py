"""One Stable-Baselines3 DQN run on our registered env, with Table 1's hyperparameters; run by ``run.py``.

``python experiments/bench/sb3_worker.py --steps N --seed S --out FILE`` times ``model.learn(total_timesteps=N)``
(wall and CPU seconds) and writes ``{"learn_s", "learn_cpu_s", "env_steps", "n_updates", "replay_bytes", ...}``
to FILE as JSON. It runs in its own process so that its whole-process wall time (Python start, imports, model
construction) can be compared with ``python -m dqn_patrol.train``'s.

Matching dqn_patrol's defaults (dqn_patrol/config.py):

* learning_rate 0.01, gamma 0.9, batch_size 32, buffer_size 20000, learning_starts 200;
* a learning step every 5 env steps (train_freq 5 steps, gradient_steps 1);
* Target_net copied every 200 learning steps: SB3 counts target_update_interval in env steps, so 200 * 5 = 1000;
* 10% random actions throughout (exploration_initial_eps = exploration_final_eps = 0.1);
* a [64, 64] ReLU MLP, RMSprop(lr, alpha=0.9) (SB3's default is Adam);
* max_grad_norm 1e10, so SB3's gradient clipping (10 by default) never bites; clip_grad_norm_ still runs, so its
  cost is counted;
* SB3's loss is smooth L1 (Huber), ours by default the MSE of eq. (5) (``agent.loss=huber`` is SB3's).

torch.set_num_threads(1) and device cpu, as dqn_patrol's training loop; no logger output (an empty SB3 Logger).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ENV_ID = "dqn_patrol/PatrolRing-v0"
LEARN_EVERY = 5  # dqn_patrol's agent.learn_every
REPLACE_TARGET_ITER = 200  # dqn_patrol's agent.replace_target_iter, in learning steps


def sb3_kwargs(seed: int) -> dict[str, object]:
    """The DQN constructor arguments that reproduce dqn_patrol's Table 1 defaults in SB3's terms."""
    import torch

    return {
        "learning_rate": 0.01,
        "gamma": 0.9,
        "batch_size": 32,
        "buffer_size": 20000,
        "learning_starts": 200,
        "train_freq": (LEARN_EVERY, "step"),
        "gradient_steps": 1,
        "target_update_interval": REPLACE_TARGET_ITER * LEARN_EVERY,  # SB3 counts env steps
        "exploration_initial_eps": 0.1,
        "exploration_final_eps": 0.1,
        "max_grad_norm": 1e10,
        "policy_kwargs": {
            "net_arch": [64, 64],
            "activation_fn": torch.nn.ReLU,
            "optimizer_class": torch.optim.RMSprop,
            "optimizer_kwargs": {"alpha": 0.9},
        },
        "device": "cpu",
        "verbose": 0,
        "seed": seed,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import gymnasium as gym
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    import dqn_patrol  # noqa: F401 - registers ENV_ID

    torch.set_num_threads(1)
    env = gym.make(ENV_ID)
    model = DQN("MlpPolicy", env, **sb3_kwargs(args.seed))  # type: ignore[arg-type]
    model.set_logger(Logger(folder=None, output_formats=[]))  # records nothing, creates no directory
    started, cpu_started = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=args.steps)
    learn_s, learn_cpu_s = time.perf_counter() - started, time.process_time() - cpu_started
    buf = model.replay_buffer
    assert buf is not None
    replay_bytes = sum(getattr(buf, k).nbytes for k in ("observations", "next_observations", "actions", "rewards"))
    replay_bytes += buf.dones.nbytes + buf.timeouts.nbytes
    result = {
        "learn_s": learn_s,
        "learn_cpu_s": learn_cpu_s,
        "env_steps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "replay_bytes": int(replay_bytes),
        "replay_capacity": int(buf.buffer_size * buf.n_envs),
        "sb3_version": stable_baselines3.__version__,
        "optimizer": type(model.policy.optimizer).__name__,
    }
    args.out.write_text(json.dumps(result))


if __name__ == "__main__":
    main()
