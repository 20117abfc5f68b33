"""The optimizers of eq. (6), by hand, on one flat float32 buffer of parameters.

Every parameter of every agent lives in one flat float32 tensor (see :class:`dqn_patrol.dqn.network.Layout`), so
one step of any of these optimizers is a handful of whole-buffer in-place operations, whatever the number of
layers or agents, on any device; both learning paths step it (the numpy path's arrays are views of the tensor).
The operations are the kernels ``torch.optim`` runs (and clamps that change no value, each said where it is),
so the updates are torch.optim's bit for bit (tests/test_optim.py).
Each update is elementwise: entry i moves by a function of its own gradient and its own state only, with one
step count for all, which is what keeps K agents stacked in one buffer independent (batched training).

The maths and the defaults are those of ``torch.optim``:

    SGD      theta <- theta - lr g
    RMSprop  v <- alpha v + (1 - alpha) g^2;   theta <- theta - lr g / (sqrt(v) + eps)          (alpha = 0.9)
    Adam     m <- b1 m + (1 - b1) g;  v <- b2 v + (1 - b2) g^2;
             theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)

A checkpoint holds each agent's rows of the step count and the named buffers (``Learner.agent_state``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

OPTIMIZERS = ("sgd", "rmsprop", "adam")
RMSPROP_ALPHA = 0.9  # the tutorial code's TensorFlow RMSProp decay (torch's default is 0.99)
# Below this, sqrt(v) + eps == eps in float32 (sqrt(tiny) ~ 1e-19 is far under half an ulp of 1e-8), so clamping
# v to it changes no update; it keeps zeros and subnormals out of torch's sqrt, which takes a slow path on them.
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


class Optimizer:
    """A step count and named state buffers, each a tensor shaped like the flat parameter buffer (on its device)."""

    buffers: tuple[str, ...] = ()  # the state's names, as torch.optim calls them

    def __init__(self, lr: float, size: int, device: torch.device | str = "cpu") -> None:
        self.lr = lr
        self.steps = 0
        self.state = {key: torch.zeros(size, device=device) for key in self.buffers}
        self._work = torch.empty(0, device=device)

    def _scratch(self, like: torch.Tensor) -> torch.Tensor:
        """A float32 work buffer shaped like ``like``, kept between steps."""
        if self._work.shape != like.shape or self._work.device != like.device:
            self._work = torch.empty_like(like)
        return self._work

    def step(self, params: torch.Tensor, grads: torch.Tensor) -> None:
        """One update of ``params`` in place from ``grads`` (both flat float32)."""
        raise NotImplementedError

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        """The torch.optim optimizer with the same hyperparameters (the tests hold each step to it)."""
        raise NotImplementedError

    def keep(self, index: torch.Tensor) -> None:
        """Keep only the entries at flat ``index`` (the parameters of the agents that go on training)."""
        self.state = {key: buf[index] for key, buf in self.state.items()}
        self._work = torch.empty(0, device=self._work.device)


class SGD(Optimizer):
    @torch.no_grad()
    def step(self, params: torch.Tensor, grads: torch.Tensor) -> None:
        self.steps += 1
        params.add_(grads, alpha=-self.lr)  # eq. (6)

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        return torch.optim.SGD(params, lr=self.lr)


class RMSprop(Optimizer):
    buffers = ("square_avg",)
    alpha, eps = RMSPROP_ALPHA, 1e-8

    def __init__(self, lr: float, size: int, init: float = 0.0, device: torch.device | str = "cpu") -> None:
        super().__init__(lr, size, device)
        # v's start: torch.optim's 0, or 1 as in the TF1 RMSProp of the tutorial code (its "ms" slot starts at ones)
        self.init = init
        self.state["square_avg"].fill_(init)

    @torch.no_grad()
    def step(self, params: torch.Tensor, grads: torch.Tensor) -> None:
        self.steps += 1
        p, g, v = params, grads, self.state["square_avg"]
        v.mul_(self.alpha).addcmul_(g, g, value=1 - self.alpha)  # v <- alpha v + (1 - alpha) g^2
        denom = self._scratch(v)
        torch.clamp_min(v, FLOAT32_TINY, out=denom).sqrt_().add_(self.eps)  # into a buffer: no allocation a step
        p.addcdiv_(g, denom, value=-self.lr)  # eq. (6), RMSProp-scaled

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        optimizer = torch.optim.RMSprop(params, lr=self.lr, alpha=self.alpha, eps=self.eps)
        if self.init:  # torch.optim starts v at 0 unless it finds a state: give it the start
            for p in params:
                optimizer.state[p] = {"step": torch.tensor(0.0), "square_avg": torch.full_like(p, self.init)}
        return optimizer


class Adam(Optimizer):
    buffers = ("exp_avg", "exp_avg_sq")
    beta1, beta2, eps = 0.9, 0.999, 1e-8

    @torch.no_grad()
    def step(self, params: torch.Tensor, grads: torch.Tensor) -> None:
        self.steps += 1
        p, g = params, grads
        m, v = self.state["exp_avg"], self.state["exp_avg_sq"]
        m.lerp_(g, 1 - self.beta1)  # m <- b1 m + (1 - b1) g
        v.mul_(self.beta2).addcmul_(g, g, value=1 - self.beta2)
        step_size = self.lr / (1 - self.beta1**self.steps)  # bias corrections, as torch.optim.Adam
        # sqrt(v) / sqrt(1 - b2^t) + eps into a kept buffer: a new one each step costs about as much as the arithmetic.
        # v >= tiny changes nothing (sqrt(tiny) / sqrt(1 - b2) ~ 3e-18 is far under half an ulp of eps) and keeps
        # zeros and subnormals out of sqrt's slow path, as in RMSprop
        denom = torch.clamp_min(v, FLOAT32_TINY, out=self._scratch(v)).sqrt_()
        denom.div_(math.sqrt(1 - self.beta2**self.steps)).add_(self.eps)
        p.addcdiv_(m, denom, value=-step_size)

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        return torch.optim.Adam(params, lr=self.lr, betas=(self.beta1, self.beta2), eps=self.eps)


def make_optimizer(
    name: str, lr: float, size: int, rmsprop_init: float = 0.0, device: torch.device | str = "cpu"
) -> Optimizer:
    """``agent.optimizer`` over a flat buffer of ``size`` parameters (``rmsprop_init``: RMSprop's v at the start)."""
    classes: dict[str, type[Optimizer]] = {"sgd": SGD, "rmsprop": RMSprop, "adam": Adam}
    if name not in classes:
        raise ValueError(f"agent.optimizer={name!r}: allowed {', '.join(OPTIMIZERS)}")
    if name == "rmsprop":
        return RMSprop(lr, size, rmsprop_init, device)
    return classes[name](lr, size, device)
