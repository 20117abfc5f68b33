"""Eval_net and Target_net (Figure 2) as parts: layers, then a head that gives what the loss reads.

A network of K stacked agents is a list of hidden layers and a head. Each part declares its named parameters
(one agent's shapes) and computes its forward pass in torch on (K, ...) tensors, agent k only ever reading row k:

    h_0 = s;   h_l = relu(layer_l(h_{l-1}));   out = head(h_H)          layer(x) = x W + b   (Dense)

- :class:`Dense`: ``W`` (in, out), ``b`` (1, out), initialised as ``nn.Linear``;
- :class:`NoisyDense`: factorised Gaussian NoisyNet (Fortunato et al. 2018),
  W = mu_W + sigma_W * f(e_in) f(e_out)^T, b = mu_b + sigma_b * f(e_out), f(e) = sign(e) sqrt|e|;
- :class:`Head`: Q (one dense layer), or dueling (Wang et al. 2016): Q = V + A - mean_a A, as one value layer and
  one advantage layer; with ``atoms`` = N > 1 every Q is a distribution over N atoms (C51, Bellemare et al.
  2017) and the head gives its logits (K, M, actions, N).

:class:`Layout` puts every parameter of every agent in one flat float32 buffer. The numpy fast path
(:func:`forward`, :func:`backward`) covers dense layers and scalar heads; the tests hold it to autograd through
the torch parts.

The paper feeds the PTZ image and the target position to "the network" without giving its layers; the
observation is a 5x5x3 window plus the target offset, so an MLP is enough (64-64 by default, ours).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import Protocol

import numpy as np
import torch
from torch import nn

Params = dict[str, torch.Tensor]  # name -> (K, *shape) for K stacked agents
Layer = tuple[np.ndarray, np.ndarray]  # the numpy path's (W (K, in, out), b (K, 1, out))


class Part(Protocol):
    """A layer: its parameters and its forward pass (K stacked agents)."""

    name: str
    hand: bool  # the numpy fast path has this part's forward and backward
    noise_size: int  # standard normals it draws per agent for one noise sample (0: none)

    def params(self) -> list[tuple[str, tuple[int, ...]]]: ...
    def init(self, g: torch.Generator) -> list[torch.Tensor]: ...
    def __call__(self, p: Params, x: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor: ...


def matmul(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """x (K, M, in) @ w (K, in, out), agent by agent: one 2-D product each, as numpy's matmul computes a stack.

    torch.bmm would batch them, but chooses its kernel by the number of matrices as well as their shape (on this
    CPU a 1 x 64 by 64 x 51 product rounds otherwise at K < 4 than at K = 32), so agent k's numbers would depend
    on how many agents share its batch; a product of one shape always takes one kernel."""
    return torch.stack([a @ b for a, b in zip(x, w, strict=True)])


class Dense:
    """x W + b."""

    hand, noise_size = True, 0

    def __init__(self, name: str, fan_in: int, fan_out: int) -> None:
        self.name, self.fan_in, self.fan_out = name, fan_in, fan_out

    def params(self) -> list[tuple[str, tuple[int, ...]]]:
        return [(f"{self.name}.weight", (self.fan_in, self.fan_out)), (f"{self.name}.bias", (1, self.fan_out))]

    def init(self, g: torch.Generator) -> list[torch.Tensor]:
        """nn.Linear's initialisation (its draws in its order), stored transposed: W (in, out)."""
        w, b = torch.empty(self.fan_out, self.fan_in), torch.empty(self.fan_out)
        nn.init.kaiming_uniform_(w, a=math.sqrt(5), generator=g)
        bound = 1 / math.sqrt(self.fan_in)
        nn.init.uniform_(b, -bound, bound, generator=g)
        return [w.T.contiguous(), b[None]]

    def __call__(self, p: Params, x: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        return matmul(x, p[f"{self.name}.weight"]) + p[f"{self.name}.bias"]


def _scaled(e: torch.Tensor) -> torch.Tensor:
    return e.sign() * e.abs().sqrt()  # f(e) of factorised noise


class NoisyDense:
    """x (mu_W + sigma_W * eps_W) + mu_b + sigma_b * eps_b, factorised noise (Fortunato et al. 2018, eq. (10)-(11));
    with no noise (``noise`` None: greedy evaluation) the means alone."""

    hand = False

    def __init__(self, name: str, fan_in: int, fan_out: int, sigma0: float) -> None:
        self.name, self.fan_in, self.fan_out, self.sigma0 = name, fan_in, fan_out, sigma0
        self.noise_size = fan_in + fan_out

    def params(self) -> list[tuple[str, tuple[int, ...]]]:
        w, b = (self.fan_in, self.fan_out), (1, self.fan_out)
        n = self.name
        return [(f"{n}.weight_mu", w), (f"{n}.weight_sigma", w), (f"{n}.bias_mu", b), (f"{n}.bias_sigma", b)]

    def init(self, g: torch.Generator) -> list[torch.Tensor]:
        """mu ~ U(-1/sqrt(in), 1/sqrt(in)), sigma = sigma0 / sqrt(in) (Fortunato et al., section 3.2)."""
        bound = 1 / math.sqrt(self.fan_in)
        w_mu = torch.empty(self.fan_in, self.fan_out).uniform_(-bound, bound, generator=g)
        b_mu = torch.empty(1, self.fan_out).uniform_(-bound, bound, generator=g)
        sigma = self.sigma0 * bound
        return [w_mu, torch.full_like(w_mu, sigma), b_mu, torch.full_like(b_mu, sigma)]

    def __call__(self, p: Params, x: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        n = self.name
        w, b = p[f"{n}.weight_mu"], p[f"{n}.bias_mu"]
        if noise is not None:  # (K, in + out) standard normals
            e_in, e_out = _scaled(noise[:, : self.fan_in]), _scaled(noise[:, self.fan_in :])
            w = w + p[f"{n}.weight_sigma"] * (e_in[:, :, None] * e_out[:, None, :])
            b = b + p[f"{n}.bias_sigma"] * e_out[:, None, :]
        return matmul(x, w) + b


class Head:
    """The last hidden layer -> logits (K, M, actions, atoms): Q values (atoms = 1) or C51's distributions."""

    def __init__(self, make: type, width: int, n_actions: int, atoms: int, dueling: bool, **kw: float) -> None:
        self.n_actions, self.atoms, self.dueling = n_actions, atoms, dueling
        if dueling:
            self.layers = [make("value", width, atoms, **kw), make("advantage", width, n_actions * atoms, **kw)]
        else:
            self.layers = [make("out", width, n_actions * atoms, **kw)]

    def __call__(self, p: Params, h: torch.Tensor, noises: Sequence[torch.Tensor | None]) -> torch.Tensor:
        k, m = h.shape[:2]
        outs = [layer(p, h, noise) for layer, noise in zip(self.layers, noises, strict=True)]
        if not self.dueling:
            return outs[0].view(k, m, self.n_actions, self.atoms)
        # V + A - mean_a A (V and A identifiable), with the actions on the last axis: every sum over actions,
        # here and in the backward pass (V's gradient), then runs along rows, as it does for one agent
        v = outs[0].view(k, m, self.atoms, 1)
        a = outs[1].view(k, m, self.atoms, self.n_actions)
        return (v + (a - a.mean(dim=-1, keepdim=True))).transpose(2, 3)


class Network:
    """The parts of K stacked networks of one shape, and their forward pass in torch."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int],
        *,
        dueling: bool = False,
        atoms: int = 1,
        noisy: bool = False,
        sigma0: float = 0.5,
    ) -> None:
        make, kw = (NoisyDense, {"sigma0": sigma0}) if noisy else (Dense, {})
        sizes = [obs_dim, *hidden]
        self.hidden: list[Part] = [make(f"hidden{i}", a, b, **kw) for i, (a, b) in enumerate(pairwise(sizes))]
        self.head = Head(make, sizes[-1], n_actions, atoms, dueling, **kw)
        self.parts: list[Part] = [*self.hidden, *self.head.layers]
        self.n_actions, self.atoms, self.dueling = n_actions, atoms, dueling
        self.noise_size = sum(part.noise_size for part in self.parts)

    @property
    def hand(self) -> bool:
        """Whether the numpy fast path computes this network: dense layers and a scalar head."""
        return all(part.hand for part in self.parts) and self.atoms == 1

    def params(self) -> list[tuple[str, tuple[int, ...]]]:
        return [entry for part in self.parts for entry in part.params()]

    def init(self, g: torch.Generator) -> list[torch.Tensor]:
        """One agent's initial parameters (Algorithm 1, line 2), part after part from ``g``."""
        return [t for part in self.parts for t in part.init(g)]

    def __call__(self, p: Params, x: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Logits (K, M, actions, atoms) for inputs ``x`` (K, M, obs_dim); ``noise`` (K, noise_size) or None."""
        noises: list[torch.Tensor | None] = []
        start = 0
        for part in self.parts:  # each noisy part's slice of the agent's noise sample
            noises.append(None if noise is None or not part.noise_size else noise[:, start : start + part.noise_size])
            start += part.noise_size
        h = x
        for layer, n in zip(self.hidden, noises, strict=False):
            h = torch.relu(layer(p, h, n))
        return self.head(p, h, noises[len(self.hidden) :])


# ----------------------------------------------------------------------------------------- the layout


class Layout:
    """Where each named parameter of K stacked agents lives in one flat buffer: name -> (K, *shape)."""

    def __init__(self, entries: Sequence[tuple[str, tuple[int, ...]]], k: int) -> None:
        self.entries, self.k = list(entries), k
        self.names = [name for name, _ in self.entries]
        self.offsets = np.cumsum([0] + [k * math.prod(s) for _, s in self.entries]).tolist()
        self.size = int(self.offsets[-1])

    def views(self, flat: torch.Tensor) -> Params:
        return {
            name: flat[a:b].view(self.k, *shape)
            for (name, shape), a, b in zip(self.entries, self.offsets[:-1], self.offsets[1:], strict=True)
        }

    def rows(self, rows: Sequence[int]) -> torch.Tensor:
        """Flat indices of agents ``rows`` (in that order), as a buffer of ``Layout(entries, len(rows))``."""
        parts = []
        for start, (_, shape) in zip(self.offsets[:-1], self.entries, strict=False):
            n = math.prod(shape)
            parts += [start + r * n + np.arange(n) for r in rows]
        return torch.from_numpy(np.concatenate(parts))


# ------------------------------------------------------------------------------- the numpy fast path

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
    """The gradient of a loss into ``grads`` (``layers``' shapes), from ``hs`` of :func:`forward` and dL/dQ ``dq``.

    The chain rule: dL/dW_l = h_{l-1}^T dz_l, dL/db_l = sum_j dz_l, dz_{l-1} = (dz_l W_l^T) * [h_{l-1} > 0];
    through the dueling head dV = sum_a dQ and dA = dQ - mean_a dQ."""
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
