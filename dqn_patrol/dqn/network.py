"""Eval_net and Target_net (Figure 2): the Q network as a layer list, in numpy for K stacked agents and in torch.

The layers are ReLU dense layers, then a head: one dense layer giving Q, or a dueling head (Wang et al. 2016)
of two dense layers, a value V and advantages A, combined as Q = V + A - mean_a A. In numpy, K agents' networks
of one shape are evaluated at once: layer l's weights are ``W`` (K, in, out) and ``b`` (K, 1, out), a batch of
inputs is (K, M, in), and ``np.matmul`` multiplies agent k's rows by agent k's weights only (one agent is K = 1).

    h_0 = s;   h_l = relu(h_{l-1} W_l + b_l);   Q = h_H W + b   or   Q = (h_H W_v + b_v) + A - mean_a A

:func:`backward` is the chain rule from any dL/dQ: dL/dW_l = h_{l-1}^T dz_l, dL/db_l = sum_j dz_l,
dz_{l-1} = (dz_l W_l^T) * [h_{l-1} > 0]; through the dueling head dV = sum_a dQ and dA = dQ - mean_a dQ.
:class:`QNetwork` is the torch twin (the autograd learner and the checkpoint format); the tests hold the two
together to float32 rounding.

The paper feeds the PTZ image and the target position to "the network" without giving its layers; the
observation is a 5x5x3 window plus the target offset, so an MLP is enough (64-64 by default, ours).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import numpy as np
import torch
from torch import nn

Layer = tuple[np.ndarray, np.ndarray]  # (W (K, in, out), b (K, 1, out))


def layer_shapes(obs_dim: int, hidden: Sequence[int], n_actions: int, dueling: bool) -> list[tuple[int, int]]:
    """(fan_in, fan_out) of every dense layer, in order: the hidden layers, then the head's one or two."""
    sizes = [obs_dim, *hidden]
    shapes = list(pairwise(sizes))
    return [*shapes, (sizes[-1], 1), (sizes[-1], n_actions)] if dueling else [*shapes, (sizes[-1], n_actions)]


TORCH_ELEMENTWISE_MIN = 8192  # elements from which a layer's bias and ReLU run in torch


def _add_bias_relu(z: np.ndarray, b: np.ndarray) -> None:
    """z <- relu(z + b) in place. Large arrays (K stacked agents' minibatches) go through torch's kernels on the
    same memory, small ones stay in numpy, whose call costs less. The two give the same values: they differ at
    most in the sign of an exact zero (relu(-0) is -0 in torch, +0 in numpy). Every nonzero number computed
    from it is the same; a +-0 added to a sum, a parameter or an optimizer state changes nothing, and nothing
    divides by an activation or stores one."""
    if z.size >= TORCH_ELEMENTWISE_MIN:
        torch.from_numpy(z).add_(torch.from_numpy(b)).relu_()
    else:
        z += b
        np.maximum(z, 0.0, out=z)


def forward(layers: Sequence[Layer], x: np.ndarray, dueling: bool) -> list[np.ndarray]:
    """The activations [h_0 = x, h_1, ..., h_H, Q] of K stacked networks for inputs ``x`` (K, M, in)."""
    hs = [x]
    n_hidden = len(layers) - (2 if dueling else 1)
    for w, b in layers[:n_hidden]:
        z = np.matmul(x, w)
        _add_bias_relu(z, b)  # ReLU between layers, none in the head
        hs.append(z)
        x = z
    if dueling:
        (wv, bv), (wa, ba) = layers[n_hidden:]
        v = np.matmul(x, wv)
        v += bv
        q = np.matmul(x, wa)
        q += ba
        q -= q.mean(axis=-1, keepdims=True)  # A - mean_a A: V and A identifiable
        q += v
    else:
        w, b = layers[-1]
        q = np.matmul(x, w)
        q += b
    hs.append(q)
    return hs


def q_values(layers: Sequence[Layer], x: np.ndarray, dueling: bool = False) -> np.ndarray:
    """Q(s, a) for every action: (K, M, in) -> (K, M, n_actions)."""
    return forward(layers, x, dueling)[-1]


def greedy_actions(layers: Sequence[Layer], obs: np.ndarray, dueling: bool = False) -> np.ndarray:
    """argmax_a Q(s, a) of K stacked networks, each on its own observation: ``obs`` (K, obs_dim) -> (K,)."""
    return q_values(layers, obs[:, None, :], dueling)[:, 0].argmax(axis=1)


def _param_grads(h: np.ndarray, dz: np.ndarray, grad: Layer, ones: np.ndarray) -> None:
    gw, gb = grad
    np.matmul(h.transpose(0, 2, 1), dz, out=gw)  # dL/dW_l = h_{l-1}^T dz_l
    np.matmul(ones, dz, out=gb)  # dL/db_l = sum over the batch (as a product: far faster than np.sum here)


def _back(dz: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.matmul(dz, w.transpose(0, 2, 1))  # dz_l W_l^T (BLAS reads the transposed view as it is)


def backward(
    layers: Sequence[Layer], hs: Sequence[np.ndarray], dq: np.ndarray, grads: Sequence[Layer], dueling: bool
) -> None:
    """The gradient of a loss into ``grads`` (``layers``' shapes), from ``hs`` of :func:`forward` and dL/dQ ``dq``."""
    n_hidden = len(layers) - (2 if dueling else 1)
    ones = np.ones((1, dq.shape[1]), dtype=dq.dtype)
    if dueling:  # Q_a = V + A_a - mean_b A_b
        head = [(n_hidden, dq.sum(axis=-1, keepdims=True)), (n_hidden + 1, dq - dq.mean(axis=-1, keepdims=True))]
    else:
        head = [(n_hidden, dq)]
    dh: np.ndarray | None = None
    for i, dz in head:
        _param_grads(hs[n_hidden], dz, grads[i], ones)
        back = _back(dz, layers[i][0])
        dh = back if dh is None else dh + back
    assert dh is not None
    for i in range(n_hidden - 1, -1, -1):
        dh *= hs[i + 1] > 0  # through layer i's ReLU: its output is > 0 exactly where its input was
        _param_grads(hs[i], dh, grads[i], ones)
        if i:
            dh = _back(dh, layers[i][0])


class QNetwork(nn.Module):
    """obs -> Q(s, a) for every action a: the torch twin of :func:`forward` (one agent)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int], dueling: bool = False) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for units in hidden:
            layers += [nn.Linear(width, units), nn.ReLU()]
            width = units
        if not dueling:
            layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.dueling = dueling
        if dueling:
            self.value = nn.Linear(width, 1)
            self.advantage = nn.Linear(width, n_actions)
        self.shapes = layer_shapes(obs_dim, hidden, n_actions, dueling)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.net(obs)
        if not self.dueling:
            return h
        a = self.advantage(h)
        return self.value(h) + (a - a.mean(dim=-1, keepdim=True))

    def linears(self) -> list[nn.Linear]:
        """The dense layers in :func:`layer_shapes` order."""
        dense = [m for m in self.net if isinstance(m, nn.Linear)]
        return [*dense, self.value, self.advantage] if self.dueling else dense
