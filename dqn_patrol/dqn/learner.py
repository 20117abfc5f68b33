"""Algorithm 1's learning step for K agents at once, composed of small pieces; one agent is K = 1.

:meth:`Learner.learn` is, for every agent on its own minibatch (the pieces in the order they run):

    Target_net <- Eval_net every C learning steps        (Figure 2; or Polyak averaging after the step, tau)
    y_j = r_j + d_j V'(s_{j+1})                          (eq. (4): targets.py, vanilla or Double DQN; C51's
                                                          projected distribution)
    L from e_j = Q(s_j, a_j; theta) - y_j                (eq. (5): losses.py, MSE or Huber, IS weights; C51's
                                                          cross-entropy)
    dL/dtheta                                            (torch.autograd through network.py's parts, or by hand)
    clip ||dL/dtheta_k|| to max_grad_norm                (per agent)
    theta_k <- optimizer step                            (eq. (6): optim.py, one flat buffer)

Every parameter of the K agents lives in three flat float32 tensors (Eval_net, Target_net, gradient) laid out
by :class:`Layout`; the Target_net update, clipping, the optimizer and the checkpoint state are written once, on
them. Only dL/dtheta has two forms: torch (the reference, every option, any device) and the numpy fast path
(dense layers with a scalar head on the CPU, several times faster for these small networks), held to the
torch form by tests/test_learner.py. Nothing agent k computes reads agent j's numbers, so agent k in a batch
computes what it computes alone; the tests check this bit for bit on each path.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NamedTuple

import numpy as np
import torch

from dqn_patrol.config import AgentConfig
from dqn_patrol.dqn.losses import cross_entropy_torch, td_loss, td_loss_torch
from dqn_patrol.dqn.network import Layout, Network, Params, backward, forward, greedy_actions, q_values
from dqn_patrol.dqn.optim import make_optimizer
from dqn_patrol.dqn.replay import Batch
from dqn_patrol.dqn.targets import (
    bootstrap_value,
    bootstrap_value_torch,
    project_distribution,
    td_target,
    td_target_torch,
)

CLIP_EPS = 1e-6  # torch.nn.utils.clip_grad_norm_'s: coefficient max_norm / (norm + 1e-6)
NUMPY, TORCH = "numpy", "torch"  # the two forms of dL/dtheta


class LearnResult(NamedTuple):
    losses: np.ndarray  # (K,) L_k of eq. (5)
    td_errors: np.ndarray  # (K, B) Q(s_j, a_j) - y_j, or C51's cross-entropy: what prioritized replay ranks by
    q_taken: np.ndarray  # (K,) the mean of Q(s_j, a_j; theta) over the minibatch (TensorBoard's train/q_mean)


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


def make_network(cfg: AgentConfig, obs_dim: int, n_actions: int) -> Network:
    """Eval_net's parts as ``agent.*`` asks: hidden widths, dueling, C51's atoms, noisy layers."""
    atoms = cfg.atoms if cfg.distributional == "c51" else 1
    return Network(
        obs_dim, n_actions, cfg.hidden, dueling=cfg.dueling, atoms=atoms, noisy=cfg.noisy, sigma0=cfg.noisy_sigma0
    )


def choose_path(cfg: AgentConfig, network: Network, device: str) -> tuple[str, str]:
    """(which form computes dL/dtheta, why): the numpy fast path wherever it covers the config, else torch."""
    if device != "cpu":
        return TORCH, f"device={device}"
    if cfg.autograd:
        return TORCH, "agent.autograd=true"
    if not network.hand:
        missing = [f"agent.distributional={cfg.distributional}"] if network.atoms > 1 else []
        missing += ["agent.noisy=true"] if cfg.noisy else []
        return TORCH, f"{' and '.join(missing)}: no numpy form"
    return NUMPY, "the numpy fast path covers this config"


def clip_grad_norm(grads: Params, max_norm: float) -> None:
    """Scale each agent's gradient so that its 2-norm over all parameters is at most ``max_norm`` (in place)."""
    sq = sum(g.square().flatten(1).sum(dim=1) for g in grads.values())
    coef = torch.clamp(max_norm / (torch.sqrt(sq) + CLIP_EPS), max=1.0)  # type: ignore[arg-type]
    for g in grads.values():
        g.mul_(coef.view(-1, *([1] * (g.dim() - 1))))


def init_params(network: Network, layout: Layout, seeds: Sequence[int], init: str) -> torch.Tensor:
    """The flat Eval_net buffer of agents ``seeds``: agent k's initial weights from a generator seeded with its seed
    (Algorithm 1, line 2), drawn as ``torch.manual_seed(seed)`` then ``nn.Linear`` layer after layer draw them."""
    flat = torch.zeros(layout.size)
    views = layout.views(flat)
    for row, seed in enumerate(seeds):
        g = torch.Generator().manual_seed(seed)
        tensors = dict(zip(layout.names, network.init(g), strict=True))
        if init == "tutorial":  # the tutorial code's TF1 initialisers, after the default draws: W ~ N(0, 0.3), b = 0.1
            for name, t in tensors.items():
                if name.endswith(("weight", "weight_mu")):  # drawn in nn.Linear's (out, in) order
                    t.copy_(torch.empty(t.shape[::-1]).normal_(0.0, 0.3, generator=g).T)
                elif name.endswith(("bias", "bias_mu")):
                    t.fill_(0.1)
        for name, t in tensors.items():
            views[name][row] = t
    return flat


class Learner:
    """Eval_net, Target_net, gradient and optimizer state of agents ``seeds`` (one row each), in flat float32
    tensors; ``path`` says which form computes dL/dtheta, and ``why``."""

    def __init__(
        self,
        cfg: AgentConfig,
        obs_dim: int,
        n_actions: int,
        seeds: Sequence[int],
        noise_rngs: Sequence[np.random.Generator] | None = None,
        device: str = "cpu",
    ) -> None:
        self.cfg, self.device = cfg, torch.device(device)
        self.network = make_network(cfg, obs_dim, n_actions)
        self.path, self.why = choose_path(cfg, self.network, device)
        self.layout = Layout(self.network.params(), len(seeds))
        self.params = init_params(self.network, self.layout, seeds, cfg.init).to(self.device)  # every Eval_net
        self.target = self.params.clone()  # Target_net <- Eval_net (Algorithm 1, line 3)
        self.grads = torch.zeros_like(self.params)
        self.optimizer = make_optimizer(cfg.optimizer, cfg.lr, self.layout.size, cfg.rmsprop_init, self.device)
        self.support = torch.linspace(cfg.v_min, cfg.v_max, self.network.atoms, device=self.device)
        # NoisyNet: one noise sample per agent for Eval_net and one for Target_net, each from the agent's own stream
        self.noise_rngs = list(noise_rngs or [])
        if self.network.noise_size and len(self.noise_rngs) != len(seeds):
            raise ValueError("noisy layers need one noise generator per agent")
        self.noise = self._draw_noise()
        self.target_noise = self._draw_noise()
        self._bind()
        self.learn_steps = 0

    def _bind(self) -> None:
        self.views, self.target_views = self.layout.views(self.params), self.layout.views(self.target)
        self.grad_views = self.layout.views(self.grads)
        if self.path == NUMPY:  # numpy views of the same memory, as the fast path's (W, b) pairs
            pairs = [(p.name + ".weight", p.name + ".bias") for p in self.network.parts]
            self.eval_layers, self.target_layers, self.grad_layers = (
                [(v[w].numpy(), v[b].numpy()) for w, b in pairs]
                for v in (self.views, self.target_views, self.grad_views)
            )

    def _draw_noise(self) -> torch.Tensor | None:
        """A fresh noise sample for every agent (K, noise_size), each from its own generator; None without noise."""
        n = self.network.noise_size
        if not n:
            return None
        draws = np.stack([rng.standard_normal(n, dtype=np.float32) for rng in self.noise_rngs])
        return torch.from_numpy(draws).to(self.device)

    def _t(self, x: np.ndarray) -> torch.Tensor:
        return torch.tensor(x, device=self.device)  # a copy: some batch arrays are read-only views

    # ------------------------------------------------------------------------------------------ acting

    def q(self, obs: np.ndarray, noisy: bool = True) -> torch.Tensor:
        """Q(s, a; theta_k) of each agent's own observations (torch path): ``obs`` (K, M, obs_dim) -> (K, M, A)."""
        with torch.no_grad():
            out = self.network(self.views, self._t(obs), self.noise if noisy else None)
            return self.q_from(out)

    def q_from(self, out: torch.Tensor) -> torch.Tensor:
        """Q from the head's output: the value itself, or the mean of C51's distribution sum_i z_i p_i."""
        if self.network.atoms == 1:
            return out[..., 0]
        return (out.softmax(dim=-1) * self.support).sum(dim=-1)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(s, a; theta_k) of each agent's own observation: ``obs`` (K, obs_dim) -> (K,) actions."""
        if self.path == NUMPY:
            return greedy_actions(self.eval_layers, obs, self.network.dueling)
        return self.q(obs[:, None, :])[:, 0].argmax(dim=-1).cpu().numpy()

    def policy(self, row: int) -> Callable[[np.ndarray], int]:
        """Agent ``row``'s greedy policy on its weights as they are now (noisy layers at their means), computed as
        K = 1 computes it."""
        act = self.act(row)
        return lambda obs: int(act(obs[None])[0])

    def act(self, row: int) -> Callable[[np.ndarray], np.ndarray]:
        """Agent ``row``'s greedy actions for many observations at once: (M, obs_dim) -> (M,), as :meth:`policy`."""
        if self.path == NUMPY:
            layers = [(w[row : row + 1], b[row : row + 1]) for w, b in self.eval_layers]
            return lambda obs: q_values(layers, obs[None], self.network.dueling)[0].argmax(axis=-1)
        mine = {name: v[row : row + 1] for name, v in self.views.items()}

        def act(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                out = self.network(mine, self._t(obs[None]))
                return self.q_from(out)[0].argmax(dim=-1).cpu().numpy()

        return act

    def weights(self, row: int) -> dict[str, torch.Tensor]:
        """A copy of agent ``row``'s Eval_net, by parameter name (train.keep_best's best weights)."""
        return self._row(self.params, row)

    def set_weights(self, row: int, weights: dict[str, torch.Tensor]) -> None:
        """Agent ``row``'s Eval_net := ``weights`` (the rest of its state as it is)."""
        self._load_row(self.params, row, weights)

    # --------------------------------------------------------------------------------- the learning step

    def learn(self, batch: Batch, weights: np.ndarray | None = None) -> LearnResult:
        """One gradient step for every agent on its own minibatch (arrays (K, B, ...))."""
        a = self.cfg
        if a.tau is None and a.target_update_env_steps is None and self.learn_steps % a.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        if self.network.noise_size:  # NoisyNet: new noise for this step, as Rainbow resamples it
            self.noise, self.target_noise = self._draw_noise(), self._draw_noise()
        # A diverging network overflows here: the training loop runs under np.errstate and reports the loss.
        losses, errors, q_taken = (self._numpy_gradient if self.path == NUMPY else self._torch_gradient)(batch, weights)
        if a.max_grad_norm is not None:
            clip_grad_norm(self.grad_views, a.max_grad_norm)
        self.optimizer.step(self.params, self.grads)  # eq. (6)
        if a.tau is not None:
            self.target.lerp_(self.params, a.tau)  # theta^- <- theta^- + tau (theta - theta^-)
        self.learn_steps += 1
        return LearnResult(losses, errors, q_taken)

    def _torch_gradient(self, batch: Batch, weights: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """dL/dtheta into ``self.grads`` by torch.autograd: the reference form of every option."""
        a, net = self.cfg, self.network
        obs, actions, rewards, next_obs, terminated, discounts = (self._t(x) for x in batch)
        with torch.no_grad():
            next_out = net(self.target_views, next_obs, self.target_noise)  # Target_net
            online = self.q_from(net(self.views, next_obs, self.noise)) if a.double else None
        # Each parameter a leaf of its own (a view of the flat buffer): the gradient of the flat buffer itself
        # would cost a full-size zero fill and sum per parameter.
        theta = {name: v.detach().requires_grad_() for name, v in self.views.items()}
        out = net(theta, obs, self.noise)  # (K, B, A, atoms)
        taken = out.gather(2, actions[:, :, None, None].expand(-1, -1, 1, out.shape[-1]))[:, :, 0]  # a_j's
        if net.atoms == 1:  # eq. (4), (5): e_j = Q(s_j, a_j) - y_j
            y = td_target_torch(
                rewards, discounts, terminated, bootstrap_value_torch(next_out[..., 0], online), a.mask_terminal
            )
            error = taken[..., 0] - y
            per = td_loss_torch(error, a.loss, a.huber_delta)
            ranked = error
        else:  # C51: the cross-entropy to the projected distribution of Z(s', a*)
            with torch.no_grad():
                next_q = self.q_from(next_out)
                best = (next_q if online is None else online).argmax(dim=-1)  # a* (Double: Eval_net's choice)
                next_probs = next_out.softmax(dim=-1).gather(2, best[:, :, None, None].expand(-1, -1, 1, net.atoms))[
                    :, :, 0
                ]
                m = project_distribution(next_probs, rewards, discounts, terminated, self.support, a.mask_terminal)
            per = cross_entropy_torch(taken.log_softmax(dim=-1), m)
            ranked = per
        if weights is not None:
            per = per * self._t(weights)  # prioritized replay's importance weights
        losses = per.sum(dim=1) / per.shape[1]
        grads = torch.autograd.grad(losses.sum(), list(theta.values()))  # agent k's loss reads only its rows
        for view, grad in zip(self.grad_views.values(), grads, strict=True):
            view.copy_(grad)
        q_taken = (taken[..., 0] if net.atoms == 1 else (taken.softmax(dim=-1) * self.support).sum(dim=-1)).mean(dim=1)
        return losses.detach().cpu().numpy(), ranked.detach().cpu().numpy(), q_taken.detach().cpu().numpy()

    def _numpy_gradient(self, batch: Batch, weights: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """dL/dtheta into ``self.grads`` by hand (dense layers, scalar head): the fast path."""
        a, d = self.cfg, self.network.dueling
        next_q = q_values(self.target_layers, batch.next_obs, d)
        online = q_values(self.eval_layers, batch.next_obs, d) if a.double else None
        value = bootstrap_value(next_q, online)
        y = td_target(batch.rewards, batch.discounts, batch.terminated, value, a.mask_terminal)  # eq. (4)
        hs = forward(self.eval_layers, batch.obs, d)
        q = hs[-1]
        k, b = batch.actions.shape
        agent, j = np.arange(k)[:, None], np.arange(b)[None, :]
        taken = q[agent, j, batch.actions]
        error = taken - y  # Q(s_j, a_j; theta) - y_j
        losses, grad = td_loss(error, a.loss, a.huber_delta, weights)  # eq. (5)
        dq = np.zeros_like(q)
        dq[agent, j, batch.actions] = grad  # dL/dQ: only the action taken
        backward(self.eval_layers, hs, dq, self.grad_layers, d)
        return losses, error, taken.mean(axis=1)

    def sync_target(self) -> None:
        self.target.copy_(self.params)

    def keep(self, rows: Sequence[int]) -> None:
        """Drop every agent but ``rows`` (positions in the batch), with its Target_net, optimizer state and noise."""
        index = self.layout.rows(rows).to(self.device)
        self.layout = Layout(self.layout.entries, len(rows))
        self.params, self.target, self.grads = self.params[index], self.target[index], self.grads[index]
        self.optimizer.keep(index)
        if self.noise is not None and self.target_noise is not None:
            self.noise, self.target_noise = self.noise[list(rows)], self.target_noise[list(rows)]
            self.noise_rngs = [self.noise_rngs[r] for r in rows]
        self._bind()

    # -------------------------------------------------------------------------------- one agent's state

    def _row(self, flat: torch.Tensor, row: int) -> dict[str, torch.Tensor]:
        return {name: v[row].detach().cpu().clone() for name, v in self.layout.views(flat).items()}

    def agent_state(self, row: int) -> dict[str, Any]:
        """Agent ``row``'s parameters, Target_net, optimizer state and noise (each by parameter name), its noise
        generator and the learning-step count: whatever the parts declare."""
        noisy = self.noise is not None and self.target_noise is not None
        return {
            "eval_net": self._row(self.params, row),
            "target_net": self._row(self.target, row),
            "optimizer": {"steps": self.optimizer.steps}
            | {key: self._row(buf, row) for key, buf in self.optimizer.state.items()},
            "noise": [self.noise[row].cpu().clone(), self.target_noise[row].cpu().clone()] if noisy else None,  # type: ignore[index]
            "noise_rng": self.noise_rngs[row].bit_generator.state if noisy else None,
            "learn_steps": self.learn_steps,
        }

    def load_agent_state(self, row: int, state: dict[str, Any]) -> None:
        for flat, saved in [(self.params, state["eval_net"]), (self.target, state["target_net"])] + [
            (buf, state["optimizer"][key]) for key, buf in self.optimizer.state.items()
        ]:
            self._load_row(flat, row, saved)
        self.optimizer.steps = int(state["optimizer"]["steps"])
        if self.noise is not None and self.target_noise is not None:
            online, target = state["noise"]
            self.noise[row], self.target_noise[row] = online.to(self.device), target.to(self.device)
            self.noise_rngs[row].bit_generator.state = state["noise_rng"]
        self.learn_steps = int(state["learn_steps"])

    def _load_row(self, flat: torch.Tensor, row: int, saved: dict[str, torch.Tensor]) -> None:
        views = self.layout.views(flat)
        if set(saved) != set(views):
            raise ValueError(f"network state has parameters {sorted(saved)}, expected {self.layout.names}")
        for name, view in views.items():
            view[row] = saved[name]
