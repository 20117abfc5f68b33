"""Algorithm 1's learning step for K agents at once, on flat numpy buffers (the CPU path; one agent is K = 1).

Agent k's Eval_net, Target_net and optimizer state are slices of three flat float32 buffers laid out by
:class:`Layout`; :meth:`StackedLearner.learn` is, for every agent on its own minibatch,

    y_j = r_j + gamma max_a' Q(s_{j+1}, a'; theta^-)        (eq. (4), Target_net)
    L_k = (1/B) sum_j (y_j - Q(s_j, a_j; theta_k))^2         (eq. (5))
    theta_k <- optimizer step on dL_k/dtheta_k               (eq. (6))

with the gradient written out by hand (:mod:`dqn_patrol.backprop`) and the optimizer stepping the whole flat
buffer at once (:mod:`dqn_patrol.optim`). Nothing agent k computes reads agent j's numbers: every matmul is per
agent and every optimizer update per entry, so agent k in a batch computes what it computes alone (K = 1); the
tests check this bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from itertools import pairwise
from typing import Any

import numpy as np
import torch

from dqn_patrol.backprop import Layer, q_values, td_loss_and_grads, td_target
from dqn_patrol.networks import QNetwork
from dqn_patrol.optim import make_optimizer, read_torch_state_dict, torch_state_dict


@contextmanager
def flush_denormals() -> Iterator[None]:
    """Inside: subnormal floats are flushed to zero (x86 FTZ/DAZ, this thread; numpy and torch alike).

    Square averages decaying towards 0 and tiny gradients pass through the subnormal range, where x86 takes a
    microcode path ~100x slower per operation: it cost a third of a learning step at K = 32. A subnormal is
    below 1.2e-38; flushing it changes an RMSprop denominator sqrt(v) + eps (eps = 1e-8) or a weight of order
    0.1 by nothing representable, so in practice the runs are the ones without flushing. The single run and the
    batch both train inside this, so they compute the same numbers.
    """
    flushing = torch.set_flush_denormal(True)  # False where the CPU cannot (then nothing changes)
    try:
        yield
    finally:
        if flushing:
            torch.set_flush_denormal(False)  # torch has no getter: back to the default


class Layout:
    """Where each layer of K stacked MLPs lives in one flat buffer: W_l as (K, in, out), then b_l as (K, 1, out).

    ``sizes`` are the layer widths [obs_dim, *hidden, n_actions]. Each tensor is one contiguous block of the
    buffer, so a view of it costs nothing and matmuls on it need no copy.
    """

    def __init__(self, sizes: Sequence[int], k: int) -> None:
        self.sizes, self.k = tuple(sizes), k
        self.shapes: list[tuple[int, ...]] = []  # one agent's stacked shapes: (in, out), (1, out), ...
        for fan_in, fan_out in pairwise(sizes):
            self.shapes += [(fan_in, fan_out), (1, fan_out)]
        self.offsets = np.cumsum([0] + [k * int(np.prod(s)) for s in self.shapes]).tolist()
        self.size = self.offsets[-1]

    def views(self, flat: np.ndarray) -> list[Layer]:
        """The (W, b) views of every layer of ``flat``."""
        t = [
            flat[a:b].reshape(self.k, *shape)
            for a, b, shape in zip(self.offsets[:-1], self.offsets[1:], self.shapes, strict=True)
        ]
        return list(zip(t[0::2], t[1::2], strict=True))

    def rows(self, rows: Sequence[int]) -> np.ndarray:
        """Flat indices of agents ``rows`` (in that order), as a buffer of ``Layout(sizes, len(rows))``."""
        parts = []
        for start, shape in zip(self.offsets[:-1], self.shapes, strict=True):  # tensor by tensor, then row by row
            n = int(np.prod(shape))
            parts += [start + r * n + np.arange(n) for r in rows]
        return np.concatenate(parts)


def to_torch_layout(stacked: np.ndarray, *, weight: bool) -> np.ndarray:
    """One agent's tensor as nn.Linear holds it: W (in, out) -> (out, in), b (1, out) -> (out,); a copy."""
    return np.ascontiguousarray(stacked.T if weight else stacked[0])


def from_torch_layout(tensor: torch.Tensor, *, weight: bool) -> np.ndarray:
    """The inverse of :func:`to_torch_layout`: nn.Linear's W (out, in) -> (in, out), b (out,) -> (1, out)."""
    a = tensor.detach().cpu().numpy()
    return a.T if weight else a[None]


def greedy_actions(layers: Sequence[Layer], obs: np.ndarray) -> np.ndarray:
    """argmax_a Q(s, a) of K stacked networks, each on its own observation: ``obs`` (K, obs_dim) -> (K,)."""
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging net; training reports it with the step
        return q_values(layers, obs[:, None, :])[:, 0].argmax(axis=1)


class StackedLearner:
    """Eval_net, Target_net and optimizer of K agents (QNetworks of one shape); ``learn`` is Algorithm 1's update."""

    def __init__(
        self, nets: Sequence[QNetwork], *, optimizer: str, lr: float, gamma: float, replace_target_iter: int
    ) -> None:
        self.gamma, self.replace_target_iter = gamma, replace_target_iter
        self.layout = Layout(nets[0].sizes, len(nets))
        self.params = np.zeros(self.layout.size, dtype=np.float32)  # every Eval_net
        self.target = np.zeros_like(self.params)  # every Target_net
        self.grads = np.zeros_like(self.params)
        self.optimizer = make_optimizer(optimizer, lr, self.layout.size)
        self._bind()
        for row, net in enumerate(nets):
            self.load_net_state(row, net.state_dict())
        self.sync_target()  # Target_net <- Eval_net (Algorithm 1, line 3)
        self.learn_steps = 0

    def _bind(self) -> None:
        self.eval_layers = self.layout.views(self.params)
        self.target_layers = self.layout.views(self.target)
        self.grad_layers = self.layout.views(self.grads)

    # ---------------------------------------------------------------------------------------- acting

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(s, a; theta_k) of each agent's own observation: ``obs`` (K, obs_dim) -> (K,) actions."""
        return greedy_actions(self.eval_layers, obs)

    def row_layers(self, row: int) -> list[Layer]:
        """Agent ``row``'s Eval_net as a K = 1 stack (views), for a greedy patrol that computes what K = 1 does."""
        return [(w[row : row + 1], b[row : row + 1]) for w, b in self.eval_layers]

    # -------------------------------------------------------------------------------------- learning

    def learn(
        self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray, terminated: np.ndarray
    ) -> np.ndarray:
        """One gradient step for every agent on its own minibatch (arrays (K, B, ...)); returns each L_k."""
        if self.learn_steps % self.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged loss is reported by the caller
            next_q = q_values(self.target_layers, next_obs)
            y = td_target(rewards, next_q, terminated, self.gamma)  # eq. (4)
            losses = td_loss_and_grads(self.eval_layers, self.grad_layers, obs, actions, y)  # eq. (5)
            self.optimizer.step(self.params, self.grads)  # eq. (6)
        self.learn_steps += 1
        return losses

    def sync_target(self) -> None:
        np.copyto(self.target, self.params)

    def keep(self, rows: Sequence[int]) -> None:
        """Drop every agent but ``rows`` (positions in the batch), with its Target_net and optimizer state."""
        index = self.layout.rows(rows)
        self.layout = Layout(self.layout.sizes, len(rows))
        self.params, self.target, self.grads = self.params[index], self.target[index], self.grads[index]
        self.optimizer.keep(index)
        self._bind()

    # -------------------------------------------------------------- one agent, in QNetwork's format

    def net_state(self, row: int, *, target: bool = False) -> dict[str, torch.Tensor]:
        """Agent ``row``'s Eval_net (or Target_net) as a QNetwork ``state_dict()``."""
        layers = self.target_layers if target else self.eval_layers
        names = QNetwork.parameter_names(self.layout.sizes)
        tensors = _agent_tensors(layers, row)
        return {
            name: torch.from_numpy(to_torch_layout(t, weight=i % 2 == 0))
            for i, (name, t) in enumerate(zip(names, tensors, strict=True))
        }

    def load_net_state(self, row: int, state: dict[str, torch.Tensor], *, target: bool = False) -> None:
        """Set agent ``row``'s Eval_net (or Target_net) from a QNetwork ``state_dict()``."""
        layers = self.target_layers if target else self.eval_layers
        names = QNetwork.parameter_names(self.layout.sizes)
        for i, (name, view) in enumerate(zip(names, _agent_tensors(layers, row), strict=True)):
            view[...] = from_torch_layout(state[name], weight=i % 2 == 0)

    def optimizer_state(self, row: int, params: Sequence[torch.Tensor]) -> dict[str, Any]:
        """Agent ``row``'s optimizer state as ``torch.optim``'s ``state_dict()`` (``params``: its torch tensors)."""
        buffers = {}
        for key, flat in self.optimizer.state.items():
            views = _agent_tensors(self.layout.views(flat), row)
            buffers[key] = [to_torch_layout(v, weight=i % 2 == 0) for i, v in enumerate(views)]
        return torch_state_dict(self.optimizer, params, buffers)

    def load_optimizer_state(self, row: int, state: dict[str, Any]) -> None:
        """Set agent ``row``'s optimizer state (and the batch's step count) from a ``torch.optim`` state_dict."""
        steps, buffers = read_torch_state_dict(self.optimizer, state, len(self.layout.shapes))
        self.optimizer.steps = steps
        for key, tensors in buffers.items():
            views = _agent_tensors(self.layout.views(self.optimizer.state[key]), row)
            if not tensors:  # saved before the first step: torch.optim's state is empty, ours all zeros
                for view in views:
                    view[...] = 0.0
                continue
            for i, (view, tensor) in enumerate(zip(views, tensors, strict=True)):
                view[...] = from_torch_layout(tensor, weight=i % 2 == 0)


def _agent_tensors(layers: Sequence[Layer], row: int) -> list[np.ndarray]:
    """Agent ``row``'s W_1, b_1, W_2, b_2, ... (views in the stacked layout, without the agent axis)."""
    return [t[row] for layer in layers for t in layer]
