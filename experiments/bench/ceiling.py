"""Section 3's in-process measures: the ceiling of the batch's arithmetic, and what the batched goal leaves it."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from experiments.bench.common import Budget, log

CEILING_SAMPLE = "replay sample"
CEILING_LEARN = "learning step (eqs. 4-6)"


def goal_budget(
    *,
    k: int,
    goal_sps: float,
    rest_sps: float,
    greedy_s: float,
    learn_every: int,
    learn_s: float,
) -> dict[str, float]:
    """What an aggregate rate of ``goal_sps`` leaves the K agents' replay sample + learning step (seconds).

    One lockstep (one env step of each of the K agents) may take k / goal_sps. The rest of the loop takes
    k / rest_sps of it (measured without learning) and the greedy patrol checks ``greedy_s`` (per lockstep);
    what is left, times ``learn_every``, is the most one stacked sample + learning step may take. ``learn_s`` is
    what it takes now.
    """
    lockstep, rest = k / goal_sps, k / rest_sps
    left = lockstep - rest - greedy_s
    per_learn = left * learn_every
    return {
        "lockstep_s": lockstep,
        "rest_s": rest,
        "greedy_s": greedy_s,
        "left_s": left,
        "learn_allowed_s": per_learn,
        "speedup_needed": learn_s / per_learn if per_learn > 0 else float("inf"),
    }


def learning_step_flops(shapes: Sequence[tuple[int, int]], batch: int) -> int:
    """Floating-point operations of the matrix products in one agent's learning step (2 per multiply-add).

    For dense layers of (fan_in, fan_out) ``shapes`` and a minibatch of ``batch``: Target_net's forward on s'
    (eq. 4), Eval_net's forward on s (eq. 5), dL/dW of every layer and dL/dh of every layer but the first (the
    input needs no gradient). Bias adds, ReLUs, the TD target and the optimizer are left out: this counts the
    least work.
    """
    macs = [fan_in * fan_out for fan_in, fan_out in shapes]
    forward = batch * sum(macs)
    return 2 * (3 * forward + batch * sum(macs[1:]))  # two forward passes and dL/dW cost one forward each


def matmul_peak(repeats: int = 7, n: int = 1024) -> float:
    """This core's float32 matrix-product rate (FLOP/s): torch on one thread, an n x n product, the fastest of
    ``repeats``. Large products run the BLAS kernel near its peak; the learning step's small ones cannot beat it.
    """
    import torch

    torch.set_num_threads(1)
    a, b = torch.rand(n, n), torch.rand(n, n)
    a @ b  # warm-up
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - started)
    return 2 * n**3 / best


def arithmetic_ceiling(budget: Budget, k: int | None = None) -> dict[str, Any]:
    """The batch's arithmetic alone, in this process: K agents' replay sample + learning step, and acting.

    An upper bound on ``train.num_seeds=K`` (K = ``k``, by default the budget's batched K; 1 bounds one agent):
    if the env, the Python of the loop, logging and the greedy patrols cost nothing, K agents would still spend
    one stacked learning step every ``learn_every`` env steps and one stacked Eval_net forward every step. The
    memory holds real transitions (random actions in the real envs); nothing else evicts the weights from the
    caches between calls, as the real loop's other work does.
    """
    import torch

    from dqn_patrol.config import compose_config
    from dqn_patrol.dqn.learner import flush_denormals
    from dqn_patrol.dqn.network import layer_shapes
    from dqn_patrol.run.loop import make_env
    from experiments.bench.learnstep import filled_step

    torch.set_num_threads(1)  # as the loop runs (the optimizer's in-place ops are torch's)
    cfg = compose_config([])
    k, a = k or budget.batched_k, cfg.agent
    env = make_env(cfg)
    shapes = layer_shapes(env.obs_dim, a.hidden, env.n_actions, a.dueling)
    step, obs = filled_step(cfg, k, budget.batched_steps)
    calls = max(20, budget.batched_steps // a.learn_every // 20)
    calls *= 20 if k == 1 else 1  # the far cheaper K = 1 step: more calls for the same precision
    rounds: list[dict[str, float]] = []  # per round: seconds per call of the sample, the learning step, acting
    with flush_denormals():
        for _ in range(5):
            r = {CEILING_SAMPLE: 0.0, CEILING_LEARN: 0.0, "act": 0.0}
            for _ in range(calls):
                sample_s, learn_s, priorities_s = step()
                r[CEILING_SAMPLE] += sample_s + priorities_s
                r[CEILING_LEARN] += learn_s
            started = time.perf_counter()
            for _ in range(calls):
                step.learner.greedy(obs)
            r["act"] = time.perf_counter() - started
            rounds.append({key: total / calls for key, total in r.items()})
    best = min(rounds, key=lambda r: r[CEILING_SAMPLE] + r[CEILING_LEARN])  # a bound should be generous
    t_learn, t_act = best[CEILING_SAMPLE] + best[CEILING_LEARN], min(r["act"] for r in rounds)
    per_step = t_learn / a.learn_every + t_act  # seconds of arithmetic per lockstep of K agents
    log(f"arithmetic ceiling K={k}: learning step {t_learn * 1e3:.2f} ms, acting {t_act * 1e6:.0f} µs")
    return {
        "k": k,
        "learn_every": a.learn_every,
        "batch_size": a.batch_size,
        "flops": k * learning_step_flops(shapes, a.batch_size),  # the K agents' matrix products
        "matmul_peak": matmul_peak(),
        "learn_s": t_learn,
        "act_s": t_act,
        "learn_only_sps": k * a.learn_every / t_learn,
        "sps": k / per_step,
        "parts_s": {name: best[name] for name in (CEILING_SAMPLE, CEILING_LEARN)},  # of the fastest round
        "rounds": rounds,
    }
