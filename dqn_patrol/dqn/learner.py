"""Algorithm 1's learning step for K agents at once, composed of small pieces; one agent is K = 1.

:meth:`HandLearner.learn` is, for every agent on its own minibatch (the pieces in the order they run):

    Target_net <- Eval_net every C learning steps        (Figure 2; or Polyak averaging after the step, tau)
    y_j = r_j + d_j V'(s_{j+1})                          (eq. (4): targets.py, vanilla or Double DQN)
    L, dL/dQ from e_j = Q(s_j, a_j; theta) - y_j         (eq. (5): losses.py, MSE or Huber, IS weights)
    dL/dtheta by the chain rule                          (network.py, dense or dueling head)
    clip ||dL/dtheta_k|| to max_grad_norm                (per agent)
    theta_k <- optimizer step                            (eq. (6): optim.py, one flat buffer)

in numpy on flat float32 buffers laid out by :class:`Layout`. :class:`TorchLearner` is the same step with
``torch.autograd`` and ``torch.optim`` (the twins of each piece), for checking the hand path and for CUDA.
Nothing agent k computes reads agent j's numbers: every product is per agent and every update per entry, so
agent k in a batch computes what it computes alone; the tests check this bit for bit.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from torch import nn

from dqn_patrol.config import AgentConfig
from dqn_patrol.dqn.losses import td_loss, td_loss_torch
from dqn_patrol.dqn.network import Layer, QNetwork, backward, forward, greedy_actions, q_values
from dqn_patrol.dqn.optim import make_optimizer, read_torch_state_dict, torch_state_dict
from dqn_patrol.dqn.replay import Batch
from dqn_patrol.dqn.targets import bootstrap_value, bootstrap_value_torch, td_target, td_target_torch

CLIP_EPS = 1e-6  # torch.nn.utils.clip_grad_norm_'s: coefficient max_norm / (norm + 1e-6)


class LearnResult(NamedTuple):
    losses: np.ndarray  # (K,) L_k of eq. (5)
    td_errors: np.ndarray  # (K, B) Q(s_j, a_j) - y_j (prioritized replay's new priorities)


class Learner(Protocol):
    """What the training loop needs of a learner (:class:`HandLearner` or :class:`TorchLearner`)."""

    learn_steps: int

    def greedy(self, obs: np.ndarray) -> np.ndarray: ...
    def policy(self, row: int) -> Callable[[np.ndarray], int]: ...
    def learn(self, batch: Batch, weights: np.ndarray | None = None) -> LearnResult: ...
    def keep(self, rows: Sequence[int]) -> None: ...
    def agent_state(self, row: int) -> dict[str, Any]: ...
    def load_agent_state(self, row: int, state: dict[str, Any]) -> None: ...


@contextmanager
def flush_denormals() -> Iterator[None]:
    """Inside: subnormal floats are flushed to zero (x86 FTZ/DAZ, this thread; numpy and torch alike).

    Square averages decaying towards 0 pass through the subnormal range, where x86 is ~100x slower per
    operation. A subnormal is below 1.2e-38: flushing it changes an RMSprop denominator sqrt(v) + 1e-8 or a
    weight of order 0.1 by nothing representable.
    """
    flushing = torch.set_flush_denormal(True)  # False where the CPU cannot (then nothing changes)
    try:
        yield
    finally:
        if flushing:
            torch.set_flush_denormal(False)  # torch has no getter: back to the default


# ------------------------------------------------------------------------------------ two small pieces


def clip_grad_norm(grads: Sequence[Layer], max_norm: float) -> None:
    """Scale each agent's gradient so that its 2-norm over all parameters is at most ``max_norm`` (in place)."""
    tensors = [t for layer in grads for t in layer]
    sq = sum(np.square(t).reshape(len(t), -1).sum(axis=1) for t in tensors)
    coef = np.minimum(max_norm / (np.sqrt(sq) + CLIP_EPS), 1.0).astype(np.float32)
    for t in tensors:
        t *= coef.reshape(-1, *([1] * (t.ndim - 1)))


def polyak_update(target: np.ndarray, params: np.ndarray, tau: float) -> None:
    """theta^- <- theta^- + tau (theta - theta^-), in place (torch's lerp, as the torch twin)."""
    torch.from_numpy(target).lerp_(torch.from_numpy(params), tau)


# ----------------------------------------------------------------------------------------- the layout


class Layout:
    """Where each dense layer of K stacked networks lives in one flat buffer: W as (K, in, out), b as (K, 1, out)."""

    def __init__(self, shapes: Sequence[tuple[int, int]], k: int) -> None:
        self.layers, self.k = list(shapes), k
        self.shapes: list[tuple[int, ...]] = []  # one agent's tensors: (in, out), (1, out), ...
        for fan_in, fan_out in shapes:
            self.shapes += [(fan_in, fan_out), (1, fan_out)]
        self.offsets = np.cumsum([0] + [k * int(np.prod(s)) for s in self.shapes]).tolist()
        self.size = self.offsets[-1]

    def views(self, flat: np.ndarray) -> list[Layer]:
        t = [
            flat[a:b].reshape(self.k, *shape)
            for a, b, shape in zip(self.offsets[:-1], self.offsets[1:], self.shapes, strict=True)
        ]
        return list(zip(t[0::2], t[1::2], strict=True))

    def rows(self, rows: Sequence[int]) -> np.ndarray:
        """Flat indices of agents ``rows`` (in that order), as a buffer of ``Layout(shapes, len(rows))``."""
        parts = []
        for start, shape in zip(self.offsets[:-1], self.shapes, strict=True):
            n = int(np.prod(shape))
            parts += [start + r * n + np.arange(n) for r in rows]
        return np.concatenate(parts)


def to_torch_layout(stacked: np.ndarray, *, weight: bool) -> np.ndarray:
    """One agent's tensor as nn.Linear holds it: W (in, out) -> (out, in), b (1, out) -> (out,); a copy."""
    return np.ascontiguousarray(stacked.T if weight else stacked[0])


def from_torch_layout(tensor: torch.Tensor, *, weight: bool) -> np.ndarray:
    a = tensor.detach().cpu().numpy()
    return a.T if weight else a[None]


def parameter_names(net: QNetwork) -> list[str]:
    """The ``state_dict()`` keys of ``net``'s weights and biases in :func:`layer_shapes` order."""
    ids = {id(p): name for name, p in net.named_parameters()}
    return [ids[id(p)] for linear in net.linears() for p in (linear.weight, linear.bias)]


# ------------------------------------------------------------------------------------ the hand path


class HandLearner:
    """Eval_net, Target_net and optimizer state of K agents in three flat numpy buffers."""

    def __init__(self, nets: Sequence[QNetwork], cfg: AgentConfig) -> None:
        self.cfg, self.dueling = cfg, cfg.dueling
        self.names = parameter_names(nets[0])
        self.layout = Layout(nets[0].shapes, len(nets))
        self.params = np.zeros(self.layout.size, dtype=np.float32)  # every Eval_net
        self.target = np.zeros_like(self.params)  # every Target_net
        self.grads = np.zeros_like(self.params)
        self.optimizer = make_optimizer(cfg.optimizer, cfg.lr, self.layout.size, cfg.rmsprop_init)
        self._bind()
        for row, net in enumerate(nets):
            self.load_net_state(row, net.state_dict())
        self.sync_target()  # Target_net <- Eval_net (Algorithm 1, line 3)
        self.learn_steps = 0

    def _bind(self) -> None:
        self.eval_layers = self.layout.views(self.params)
        self.target_layers = self.layout.views(self.target)
        self.grad_layers = self.layout.views(self.grads)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(s, a; theta_k) of each agent's own observation: ``obs`` (K, obs_dim) -> (K,) actions."""
        return greedy_actions(self.eval_layers, obs, self.dueling)

    def policy(self, row: int) -> Callable[[np.ndarray], int]:
        """Agent ``row``'s greedy policy on its weights as they are now, computed as K = 1 computes it."""
        layers = [(w[row : row + 1], b[row : row + 1]) for w, b in self.eval_layers]
        return lambda obs: int(greedy_actions(layers, obs[None], self.dueling)[0])

    def learn(self, batch: Batch, weights: np.ndarray | None = None) -> LearnResult:
        """One gradient step for every agent on its own minibatch (arrays (K, B, ...))."""
        a, d = self.cfg, self.dueling
        if a.tau is None and self.learn_steps % a.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        # A diverging network overflows here: the training loop runs under np.errstate and reports the loss.
        next_q = q_values(self.target_layers, batch.next_obs, d)
        online = q_values(self.eval_layers, batch.next_obs, d) if a.double else None
        value = bootstrap_value(next_q, online)
        y = td_target(batch.rewards, batch.discounts, batch.terminated, value, a.mask_terminal)  # eq. (4)
        hs = forward(self.eval_layers, batch.obs, d)
        q = hs[-1]
        k, b = batch.actions.shape
        agent, j = np.arange(k)[:, None], np.arange(b)[None, :]
        error = q[agent, j, batch.actions] - y  # Q(s_j, a_j; theta) - y_j
        losses, grad = td_loss(error, a.loss, a.huber_delta, weights)  # eq. (5)
        dq = np.zeros_like(q)
        dq[agent, j, batch.actions] = grad  # dL/dQ: only the action taken
        backward(self.eval_layers, hs, dq, self.grad_layers, d)
        if a.max_grad_norm is not None:
            clip_grad_norm(self.grad_layers, a.max_grad_norm)
        self.optimizer.step(self.params, self.grads)  # eq. (6)
        if a.tau is not None:
            polyak_update(self.target, self.params, a.tau)
        self.learn_steps += 1
        return LearnResult(losses, error)

    def sync_target(self) -> None:
        np.copyto(self.target, self.params)

    def keep(self, rows: Sequence[int]) -> None:
        """Drop every agent but ``rows`` (positions in the batch), with its Target_net and optimizer state."""
        index = self.layout.rows(rows)
        self.layout = Layout(self.layout.layers, len(rows))
        self.params, self.target, self.grads = self.params[index], self.target[index], self.grads[index]
        self.optimizer.keep(index)
        self._bind()

    # -------------------------------------------------------------- one agent, in QNetwork's format

    def _tensors(self, flat: np.ndarray, row: int) -> list[np.ndarray]:
        return [t[row] for layer in self.layout.views(flat) for t in layer]

    def net_state(self, row: int, *, target: bool = False) -> dict[str, torch.Tensor]:
        """Agent ``row``'s Eval_net (or Target_net) as a QNetwork ``state_dict()``."""
        tensors = self._tensors(self.target if target else self.params, row)
        return {
            name: torch.from_numpy(to_torch_layout(t, weight=i % 2 == 0))
            for i, (name, t) in enumerate(zip(self.names, tensors, strict=True))
        }

    def load_net_state(self, row: int, state: dict[str, torch.Tensor], *, target: bool = False) -> None:
        views = self._tensors(self.target if target else self.params, row)
        if set(state) != set(self.names):
            raise ValueError(f"network state has parameters {sorted(state)}, expected {self.names}")
        for i, (name, view) in enumerate(zip(self.names, views, strict=True)):
            view[...] = from_torch_layout(state[name], weight=i % 2 == 0)

    def agent_state(self, row: int) -> dict[str, Any]:
        """Agent ``row``'s networks and optimizer state (torch.optim's format) and the learning-step count."""
        buffers = {
            key: [to_torch_layout(v, weight=i % 2 == 0) for i, v in enumerate(self._tensors(flat, row))]
            for key, flat in self.optimizer.state.items()
        }
        params = [torch.zeros(1) for _ in self.layout.shapes]  # only their number matters (param_groups)
        return {
            "eval_net": self.net_state(row),
            "target_net": self.net_state(row, target=True),
            "optimizer": torch_state_dict(self.optimizer, params, buffers),
            "learn_steps": self.learn_steps,
        }

    def load_agent_state(self, row: int, state: dict[str, Any]) -> None:
        self.load_net_state(row, state["eval_net"])
        self.load_net_state(row, state["target_net"], target=True)
        steps, buffers = read_torch_state_dict(self.optimizer, state["optimizer"], len(self.layout.shapes))
        self.optimizer.steps = steps
        for key, tensors in buffers.items():
            views = self._tensors(self.optimizer.state[key], row)
            for i, view in enumerate(views):  # saved before the first step: torch.optim's state is empty
                view[...] = from_torch_layout(tensors[i], weight=i % 2 == 0) if tensors else 0.0
        self.learn_steps = int(state["learn_steps"])


# ----------------------------------------------------------------------------------- the torch twin


class TorchLearner:
    """The same learning step with ``torch.autograd`` and ``torch.optim``, one network per agent."""

    def __init__(self, nets: Sequence[QNetwork], cfg: AgentConfig, device: str = "cpu") -> None:
        self.cfg, self.device = cfg, torch.device(device)
        self.nets = [net.to(self.device) for net in nets]
        self.targets = [_clone(net) for net in self.nets]
        self.optimizers = [
            make_optimizer(cfg.optimizer, cfg.lr, 0, cfg.rmsprop_init).torch_optimizer(list(n.parameters()))
            for n in nets
        ]
        self.learn_steps = 0

    def _t(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.array(x)).to(self.device)  # a copy: some batch arrays are read-only views

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return np.array([int(net(self._t(obs[k : k + 1])).argmax(dim=1).item()) for k, net in enumerate(self.nets)])

    def policy(self, row: int) -> Callable[[np.ndarray], int]:
        net = self.nets[row]

        def act(obs: np.ndarray) -> int:
            with torch.no_grad():
                return int(net(self._t(obs[None])).argmax(dim=1).item())

        return act

    def learn(self, batch: Batch, weights: np.ndarray | None = None) -> LearnResult:
        a = self.cfg
        losses, errors = [], []
        for k, (net, target, opt) in enumerate(zip(self.nets, self.targets, self.optimizers, strict=True)):
            if a.tau is None and self.learn_steps % a.replace_target_iter == 0:
                target.load_state_dict(net.state_dict())
            obs, actions, rewards, next_obs, terminated, discounts = (self._t(x[k]) for x in batch)
            with torch.no_grad():
                value = bootstrap_value_torch(target(next_obs), net(next_obs) if a.double else None)
                y = td_target_torch(rewards, discounts, terminated, value, a.mask_terminal)
            error = net(obs).gather(1, actions.unsqueeze(1)).squeeze(1) - y
            w = None if weights is None else self._t(weights[k])
            loss = td_loss_torch(error, a.loss, a.huber_delta, w)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if a.max_grad_norm is not None:
                nn.utils.clip_grad_norm_(list(net.parameters()), a.max_grad_norm)
            opt.step()
            if a.tau is not None:
                with torch.no_grad():
                    for pt, p in zip(target.parameters(), net.parameters(), strict=True):
                        pt.lerp_(p, a.tau)
            losses.append(float(loss.item()))
            errors.append(error.detach().cpu().numpy())
        self.learn_steps += 1
        return LearnResult(np.array(losses, dtype=np.float32), np.stack(errors))

    def keep(self, rows: Sequence[int]) -> None:
        self.nets = [self.nets[r] for r in rows]
        self.targets = [self.targets[r] for r in rows]
        self.optimizers = [self.optimizers[r] for r in rows]

    def agent_state(self, row: int) -> dict[str, Any]:
        return {
            "eval_net": _copy(self.nets[row].state_dict()),
            "target_net": _copy(self.targets[row].state_dict()),
            "optimizer": self.optimizers[row].state_dict(),
            "learn_steps": self.learn_steps,
        }

    def load_agent_state(self, row: int, state: dict[str, Any]) -> None:
        self.nets[row].load_state_dict(state["eval_net"])
        self.targets[row].load_state_dict(state["target_net"])
        self.optimizers[row].load_state_dict(state["optimizer"])
        self.learn_steps = int(state["learn_steps"])


def _clone(net: QNetwork) -> QNetwork:
    target = copy.deepcopy(net)
    target.requires_grad_(False)
    return target


def _copy(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone(memory_format=torch.contiguous_format) for k, v in state.items()}


def make_learner(nets: Sequence[QNetwork], cfg: AgentConfig, device: str = "cpu") -> HandLearner | TorchLearner:
    """The hand numpy learner on the CPU; the torch-autograd twin with ``agent.autograd`` or on CUDA."""
    if cfg.autograd or device != "cpu":
        return TorchLearner(nets, cfg, device)
    return HandLearner(nets, cfg)
