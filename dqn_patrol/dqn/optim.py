"""The optimizers of eq. (6), by hand, on one flat float32 buffer of parameters.

Every parameter of every agent lives in one flat numpy array (see :class:`dqn_patrol.dqn.learner.Layout`), so one
step of any of these optimizers is a handful of whole-buffer in-place operations, whatever the number of layers
or agents. The operations are torch's in-place tensor ops on zero-copy views of the numpy buffers: the same
kernels ``torch.optim`` runs (so the updates are torch.optim's bit for bit, which tests/test_optim.py checks).
Each update is elementwise: entry i moves by a function of its own gradient and its own state only, with one
step count for all, which is what keeps K agents stacked in one buffer independent (batched training).

The maths and the defaults are those of ``torch.optim`` (the autograd path, used on CUDA, steps those):

    SGD      theta <- theta - lr g
    RMSprop  v <- alpha v + (1 - alpha) g^2;   theta <- theta - lr g / (sqrt(v) + eps)          (alpha = 0.9)
    Adam     m <- b1 m + (1 - b1) g;  v <- b2 v + (1 - b2) g^2;
             theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)

Their state converts to and from ``torch.optim``'s ``state_dict()`` format (:func:`torch_state_dict`), so a
checkpoint holds the same thing whichever path wrote it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

OPTIMIZERS = ("sgd", "rmsprop", "adam")
RMSPROP_ALPHA = 0.9  # the tutorial code's TensorFlow RMSProp decay (torch's default is 0.99)
# Below this, sqrt(v) + eps == eps in float32 (sqrt(tiny) ~ 1e-19 is far under half an ulp of 1e-8), so clamping
# v to it changes no update; it keeps zeros and subnormals out of torch's sqrt, which takes a slow path on them.
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


class Optimizer:
    """A step count and named state buffers, each shaped like the flat parameter buffer."""

    buffers: tuple[str, ...] = ()  # the state's names, as torch.optim calls them

    def __init__(self, lr: float, size: int) -> None:
        self.lr = lr
        self.steps = 0
        self.state = {key: np.zeros(size, dtype=np.float32) for key in self.buffers}
        self._views: dict[int, tuple[np.ndarray, torch.Tensor]] = {}
        self._work = torch.empty(0)

    def _scratch(self, size: int) -> torch.Tensor:
        """A float32 work buffer of ``size`` entries, kept between steps."""
        if self._work.numel() != size:
            self._work = torch.empty(size)
        return self._work

    def _torch(self, a: np.ndarray) -> torch.Tensor:
        """A zero-copy torch view of a flat buffer, made once per buffer (``torch.from_numpy`` is µs per call)."""
        cached = self._views.get(id(a))
        if cached is None or cached[0] is not a:
            cached = self._views[id(a)] = (a, torch.from_numpy(a))
        return cached[1]

    def step(self, params: np.ndarray, grads: np.ndarray) -> None:
        """One update of ``params`` in place from ``grads`` (both flat float32)."""
        raise NotImplementedError

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        """The torch.optim optimizer with the same hyperparameters (for the autograd path and the state format)."""
        raise NotImplementedError

    def keep(self, index: np.ndarray) -> None:
        """Keep only the entries at flat ``index`` (the parameters of the agents that go on training)."""
        self.state = {key: buf[index] for key, buf in self.state.items()}
        self._views = {}


class SGD(Optimizer):
    def step(self, params: np.ndarray, grads: np.ndarray) -> None:
        self.steps += 1
        self._torch(params).add_(self._torch(grads), alpha=-self.lr)  # eq. (6)

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        return torch.optim.SGD(params, lr=self.lr)


class RMSprop(Optimizer):
    buffers = ("square_avg",)
    alpha, eps = RMSPROP_ALPHA, 1e-8

    def __init__(self, lr: float, size: int, init: float = 0.0) -> None:
        super().__init__(lr, size)
        # v's start: torch.optim's 0, or 1 as in the TF1 RMSProp of the tutorial code (its "ms" slot starts at ones)
        self.init = init
        self.state["square_avg"].fill(init)

    def step(self, params: np.ndarray, grads: np.ndarray) -> None:
        self.steps += 1
        p, g, v = (self._torch(a) for a in (params, grads, self.state["square_avg"]))
        v.mul_(self.alpha).addcmul_(g, g, value=1 - self.alpha)  # v <- alpha v + (1 - alpha) g^2
        denom = self._scratch(params.size)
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

    def step(self, params: np.ndarray, grads: np.ndarray) -> None:
        self.steps += 1
        p, g = self._torch(params), self._torch(grads)
        m, v = self._torch(self.state["exp_avg"]), self._torch(self.state["exp_avg_sq"])
        m.lerp_(g, 1 - self.beta1)  # m <- b1 m + (1 - b1) g
        v.mul_(self.beta2).addcmul_(g, g, value=1 - self.beta2)
        step_size = self.lr / (1 - self.beta1**self.steps)  # bias corrections, as torch.optim.Adam
        denom = (v.sqrt() / math.sqrt(1 - self.beta2**self.steps)).add_(self.eps)
        p.addcdiv_(m, denom, value=-step_size)

    def torch_optimizer(self, params: Sequence[torch.Tensor]) -> torch.optim.Optimizer:
        return torch.optim.Adam(params, lr=self.lr, betas=(self.beta1, self.beta2), eps=self.eps)


def make_optimizer(name: str, lr: float, size: int, rmsprop_init: float = 0.0) -> Optimizer:
    """``agent.optimizer`` over a flat buffer of ``size`` parameters (``rmsprop_init``: RMSprop's v at the start)."""
    classes: dict[str, type[Optimizer]] = {"sgd": SGD, "rmsprop": RMSprop, "adam": Adam}
    if name not in classes:
        raise ValueError(f"agent.optimizer={name!r}: allowed {', '.join(OPTIMIZERS)}")
    if name == "rmsprop":
        return RMSprop(lr, size, rmsprop_init)
    return classes[name](lr, size)


def torch_state_dict(
    optimizer: Optimizer, params: Sequence[torch.Tensor], buffers: dict[str, list[np.ndarray]]
) -> dict[str, Any]:
    """One agent's optimizer state in ``torch.optim``'s ``state_dict()`` format.

    ``params`` are that agent's torch parameters in QNetwork order, ``buffers[key][i]`` its state for parameter
    i in the parameter's own shape. The param_groups come from the matching torch optimizer, so the autograd
    path (CUDA) loads what the numpy path saved, and the other way round.
    """
    groups = optimizer.torch_optimizer(params).state_dict()["param_groups"]
    state: dict[int, dict[str, torch.Tensor]] = {}
    started = optimizer.steps or any(buf.any() for buf in optimizer.state.values())
    if started and optimizer.buffers:  # torch.optim keeps no state before the first step (unless given a start)
        for i in range(len(params)):
            entry = {"step": torch.tensor(float(optimizer.steps))}
            entry.update({key: torch.from_numpy(buffers[key][i].copy()) for key in optimizer.buffers})
            state[i] = entry
    return {"state": state, "param_groups": groups}


def read_torch_state_dict(optimizer: Optimizer, state: dict[str, Any], n_params: int) -> tuple[int, dict[str, list]]:
    """(step count, ``{key: [tensor per parameter]}``) from a ``torch.optim`` state_dict (the inverse above).

    A state saved before the first step holds no entries: the lists are then empty (all-zero state).
    """
    groups = state["param_groups"]
    if len(groups) != 1 or len(groups[0]["params"]) != n_params:
        raise ValueError(f"optimizer state has {len(groups)} groups, expected 1 of {n_params} parameters")
    entries = state["state"]
    if not entries or not optimizer.buffers:
        return 0, {key: [] for key in optimizer.buffers}
    steps = int(entries[0]["step"])
    return steps, {key: [entries[i][key] for i in range(n_params)] for key in optimizer.buffers}
