"""Section 9: the learning step's matrix products alone, as the hand learner calls them, and through torch.bmm.

They are a floor under any learning step that calls them as the learner does: what the step spends beyond them
(bias adds, ReLUs, the TD target, the loss, RMSprop, the replay sample, each a numpy or torch call) is what fewer,
fused calls could save. ``torch.bmm`` (another BLAS, other roundings) is timed on the same operands to show
whether swapping the library would help.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from experiments.bench.ceiling import learning_step_flops
from experiments.bench.common import Budget, fmt, log, median, table
from experiments.bench.throughput import sb3_sps

Product = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # a, b and the output buffer (None: allocated)


def learner_products(shapes: Sequence[tuple[int, int]], k: int, batch: int, seed: int = 0) -> list[Product]:
    """The products of one learning step of K stacked dense networks, in the order and form network.py calls them.

    Target_net's and Eval_net's forward passes (h_{l-1} W_l, each twice), then per layer from the head down:
    dL/dW_l = h_{l-1}^T dz_l and dL/db_l = 1^T dz_l into the gradient buffers, and dz_l W_l^T for every layer
    but the first. The operands are random of the real shapes (a product's time does not depend on its values).
    """
    rng = np.random.default_rng(seed)

    def rand(*shape: int) -> np.ndarray:
        return rng.random(shape, dtype=np.float32)

    weights = [rand(k, fan_in, fan_out) for fan_in, fan_out in shapes]
    inputs = [rand(k, batch, fan_in) for fan_in, _ in shapes]  # h_{l-1} of each layer
    grads = [rand(k, batch, fan_out) for _, fan_out in shapes]  # dz_l of each layer
    ones = np.ones((1, batch), dtype=np.float32)
    products: list[Product] = [(h, w, None) for _ in range(2) for h, w in zip(inputs, weights, strict=True)]
    for i in reversed(range(len(shapes))):
        products.append((inputs[i].transpose(0, 2, 1), grads[i], np.empty_like(weights[i])))
        products.append((ones, grads[i], np.empty((k, 1, shapes[i][1]), dtype=np.float32)))
        if i:
            products.append((grads[i], weights[i].transpose(0, 2, 1), None))
    return products


def _batched(x: Any, k: int) -> Any:
    """``x`` with a batch axis of K (a 2-D 1^T broadcast over the agents, as np.matmul broadcasts it)."""
    return x.expand(k, -1, -1) if x.dim() == 2 else x


def products_alone(budget: Budget, rounds: int = 5) -> dict[str, Any]:
    """The products of one learning step, numpy (as the learner) and torch.bmm, and the whole sample + learning
    step, at K = 1 and the batched K: the three alternate within each of ``rounds`` rounds (the order rotating),
    so that a phase of the machine moves all three; the fastest round of each, and the median per-round share."""
    import torch

    from dqn_patrol.config import compose_config
    from dqn_patrol.dqn.learner import flush_denormals
    from dqn_patrol.dqn.network import layer_shapes
    from dqn_patrol.run.loop import make_env
    from experiments.bench.learnstep import LearningStep, filled_step

    torch.set_num_threads(1)
    cfg = compose_config([])
    a, env = cfg.agent, make_env(cfg)
    if a.dueling:
        raise ValueError("section 9 lists the products of a dense head only (agent.dueling=false)")
    shapes = layer_shapes(env.obs_dim, a.hidden, env.n_actions, a.dueling)
    out: dict[str, Any] = {"shapes": shapes, "batch_size": a.batch_size, "rounds": rounds, "by_k": {}}
    for k in (1, budget.batched_k):
        products = learner_products(shapes, k, a.batch_size)
        # The same operands (views, no copies) for torch.bmm, which wants a batch axis on both: 1^T gets K.
        pairs = [(_batched(torch.from_numpy(x), k), torch.from_numpy(y)) for x, y, _ in products]
        step, _ = filled_step(cfg, k, budget.batched_steps)

        def numpy_step(products: list[Product] = products) -> None:
            for x, y, o in products:
                if o is None:
                    np.matmul(x, y)
                else:
                    np.matmul(x, y, out=o)

        def torch_step(pairs: list[tuple[torch.Tensor, torch.Tensor]] = pairs) -> None:
            for x, y in pairs:
                torch.bmm(x, y)

        def whole_step(step: LearningStep = step) -> float:
            return sum(step())  # the sample, learning step and priority update, as the ceilings add them

        arms: dict[str, Callable[[], float | None]] = {
            "numpy_s": numpy_step,
            "torch_bmm_s": torch_step,
            "step_s": whole_step,
        }
        calls = 400 if k == 1 else 20
        per_round: dict[str, list[float]] = {name: [] for name in arms}
        with flush_denormals():  # as the loop runs the learning step
            for arm in arms.values():
                arm()  # warm-up
            names = list(arms)
            for r in range(rounds):
                for name in names[r % len(names) :] + names[: r % len(names)]:  # the order rotates by round
                    started, inside = time.perf_counter(), 0.0
                    for _ in range(calls):
                        inside += arms[name]() or 0.0
                    elapsed = inside if name == "step_s" else time.perf_counter() - started
                    per_round[name].append(elapsed / calls)
        best = {name: min(times) for name, times in per_round.items()}
        share = median([x / y for x, y in zip(per_round["numpy_s"], per_round["step_s"], strict=True)])
        log(
            f"products K={k}: numpy {best['numpy_s'] * 1e6:.0f} µs, torch.bmm {best['torch_bmm_s'] * 1e6:.0f} µs, "
            f"the whole step {best['step_s'] * 1e6:.0f} µs"
        )
        res: dict[str, Any] = {
            "calls": len(products),
            "flops": k * learning_step_flops(shapes, a.batch_size),
            **best,
            "share": share,  # products / step: the median of the rounds' ratios
            "rounds_s": per_round,
        }
        out["by_k"][k] = res
    return out


def lines(res: dict[str, Any]) -> list[str]:
    pr = res["products"]
    rows = [
        [
            str(k),
            str(p["calls"]),
            fmt(p["numpy_s"] * 1e6),
            f"{p['flops'] / p['numpy_s'] / 1e9:.0f}",
            fmt(p["torch_bmm_s"] * 1e6),
            fmt(p["step_s"] * 1e6),
            f"{p['share']:.0%}",
        ]
        for k, p in pr["by_k"].items()
    ]
    one, c1 = pr["by_k"][1], res["ceiling_single"]
    floor_sps = 1 / (one["numpy_s"] / c1["learn_every"] + c1["act_s"])
    sb3 = sb3_sps(res)
    vs = f", {floor_sps / sb3:.1f}x SB3" if sb3 else ""
    return [
        "",
        "## 9. The learning step's matrix products alone",
        "",
        "The products of one sample + learning step, as the hand learner calls them (np.matmul, numpy's BLAS: "
        "two forward passes, dL/dW, dL/db and dL/dh), on operands of the real shapes, the same operands through "
        "torch.bmm (another BLAS, other roundings), and the whole sample + learning step (*step*, timed as the "
        f"ceilings of sections 1 and 3 time it), in {pr['rounds']} rounds in rotating order; the fastest round of "
        "each, and *products / step* the median of the rounds' ratios. The operands are the same at every call, "
        "so they stay in the caches. *GFLOP/s*: section 3's count of the products' FLOPs (dL/db's sums left out) "
        "over the numpy time.",
        "",
        *table(
            ["K", "products", "numpy µs", "GFLOP/s", "torch.bmm µs", "step µs", "products / step"],
            rows,
        ),
        "",
        f"If one agent's step took only its products at their numpy cost, with acting as in section 1 "
        f"({c1['act_s'] * 1e6:.1f} µs), its arithmetic would allow {fmt(floor_sps)} env steps/s{vs}, with the env "
        "and the loop costing nothing. Products computed nearer this core's peak (section 3) would allow more.",
        "",
    ]
