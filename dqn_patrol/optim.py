"""RMSprop's update, bit for bit ``torch.optim.RMSprop.step()``, without the slow square root on zeros.

    v <- alpha v + (1 - alpha) g^2;   theta <- theta - lr g / (sqrt(v) + eps)

torch's ``sqrt`` takes a slow path for zeros and subnormals, and the square averages of a DQN hold many (weights
of inputs that are always 0, dead ReLUs); :func:`rmsprop_step` clamps v to the smallest normal float first, which
changes ``sqrt(v) + eps`` by nothing (checked by :func:`rmsprop_step_applies`).
"""

from __future__ import annotations

import torch

FLOAT32_TINY = float(torch.finfo(torch.float32).tiny)  # the smallest normal float32


def rmsprop_step_applies(optimizer: torch.optim.Optimizer) -> bool:
    """Whether :func:`rmsprop_step` computes exactly what ``optimizer.step()`` would."""
    if not isinstance(optimizer, torch.optim.RMSprop):
        return False
    d = optimizer.defaults
    plain = not (d["momentum"] or d["centered"] or d["weight_decay"] or d["maximize"] or d["differentiable"])
    eps = torch.tensor(d["eps"], dtype=torch.float32)
    return plain and not d["capturable"] and bool(eps + FLOAT32_TINY**0.5 == eps)


@torch.no_grad()
def rmsprop_step(optimizer: torch.optim.Optimizer) -> None:
    """``torch.optim.RMSprop.step()`` (no momentum, not centered, no weight decay), numerically the same, faster.

    torch's ``sqrt`` takes a slow path for zeros and subnormals, and the square averages of a DQN hold many
    (rows of Eval_net's first layer whose inputs are always 0, dead ReLUs): at K=32 it took about 1.8 ms of a
    4 ms learning step. Clamping the square average to the smallest normal float first changes
    ``sqrt(v) + eps`` by nothing (``sqrt(tiny) ~ 1e-19`` is far below half an ulp of ``eps``, which
    :func:`rmsprop_step_applies` checks), so every parameter update is bit for bit torch's.
    """
    for group in optimizer.param_groups:
        lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
        for p in group["params"]:
            if p.grad is None:
                continue
            state = optimizer.state[p]
            if not state:  # as RMSprop._init_group
                state["step"] = torch.zeros((), dtype=torch.float32)
                state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["step"] += 1
            square_avg, grad = state["square_avg"], p.grad
            square_avg.mul_(alpha).addcmul_(grad, grad, value=1 - alpha)
            avg = square_avg.clamp_min(FLOAT32_TINY).sqrt_().add_(eps)
            p.addcdiv_(grad, avg, value=-lr)
