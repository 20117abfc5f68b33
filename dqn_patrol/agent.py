"""The DQN agent of Algorithm 1: epsilon-greedy acting, the TD target of eq. (4), the MSE loss of eq. (5).

Epsilon convention. Table 1's "e-greedy 0.9" follows the tutorial code the paper builds on, where it is the
probability of acting *greedily*; Algorithm 1 writes epsilon for the probability of a *random* action. We
keep Table 1's number and name: ``epsilon_greedy`` is P(greedy action), so 0.9 means 10% random actions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from dqn_patrol.backprop import Layer
from dqn_patrol.learner import StackedLearner
from dqn_patrol.networks import QNetwork
from dqn_patrol.optim import OPTIMIZERS, make_optimizer
from dqn_patrol.replay import Batch


def td_target(rewards: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. (4) in torch, for the autograd path (:func:`dqn_patrol.backprop.td_target` is the numpy one)."""
    return rewards + gamma * (~terminated).to(rewards.dtype) * next_q.max(dim=1).values


class DQNAgent:
    """Eval_net, Target_net, the optimizer and the exploration generator of one agent.

    Two paths compute the same update. On the CPU, :class:`dqn_patrol.learner.StackedLearner` (K = 1) does it in
    numpy with the gradient written out by hand, and Eval_net's and Target_net's torch parameters are views of
    its buffers, so ``eval_net`` is always the network being trained. On CUDA (or with ``autograd=True``, for
    checking the hand-written gradient) ``torch.autograd`` and ``torch.optim`` do it. Both keep their state in
    the same ``state_dict()`` format.
    """

    def __init__(
        self,
        *,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int],
        lr: float,
        gamma: float,
        epsilon_greedy: float,
        replace_target_iter: int,
        optimizer: str,
        rng: np.random.Generator,
        device: str | torch.device = "cpu",
        autograd: bool = False,
    ) -> None:
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"agent.optimizer={optimizer!r}: allowed {', '.join(OPTIMIZERS)}")
        self.n_actions = n_actions
        self.gamma = gamma
        self.epsilon_greedy = epsilon_greedy
        self.replace_target_iter = replace_target_iter
        self.rng = rng
        self.device = torch.device(device)
        self.eval_net = QNetwork(obs_dim, n_actions, hidden).to(self.device)
        self.target_net = QNetwork(obs_dim, n_actions, hidden).to(self.device)
        self.target_net.load_state_dict(self.eval_net.state_dict())
        self.target_net.requires_grad_(False)
        self.learner: StackedLearner | None = None
        self.optimizer: torch.optim.Optimizer | None = None
        if self.device.type == "cpu" and not autograd:
            self.learner = StackedLearner(
                [self.eval_net], optimizer=optimizer, lr=lr, gamma=gamma, replace_target_iter=replace_target_iter
            )
            share_memory(self.eval_net, self.learner.eval_layers)
            share_memory(self.target_net, self.learner.target_layers)
        else:  # torch.optim's SGD (eq. (6)), RMSprop (alpha 0.9, the tutorial code's) or Adam
            self.optimizer = make_optimizer(optimizer, lr, 0).torch_optimizer(list(self.eval_net.parameters()))
        self._learn_steps = 0

    @property
    def learn_steps(self) -> int:
        return self.learner.learn_steps if self.learner is not None else self._learn_steps

    # ---------------------------------------------------------------------------------------- acting

    def greedy(self, obs: np.ndarray) -> int:
        """a = argmax_a Q(s, a; theta) (Algorithm 1, "select optimal action")."""
        if self.learner is not None:
            return int(self.learner.greedy(obs[None])[0])
        with torch.no_grad():
            q = self.eval_net(torch.from_numpy(obs).to(self.device).unsqueeze(0))
        return int(q.argmax(dim=1).item())

    def act(self, obs: np.ndarray) -> int:
        """Epsilon-greedy: greedy with probability ``epsilon_greedy`` (Table 1), else uniform at random."""
        if self.rng.random() < self.epsilon_greedy:
            return self.greedy(obs)
        return int(self.rng.integers(self.n_actions))

    # -------------------------------------------------------------------------------------- learning

    def learn(self, batch: Batch) -> float:
        """One gradient step of Algorithm 1 on a minibatch; returns the loss L(theta) of eq. (5)."""
        if self.learner is not None:
            return float(self.learner.learn(*(x[None] for x in batch))[0])  # the same update, by hand (K = 1)
        assert self.optimizer is not None
        if self._learn_steps % self.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        obs, actions, rewards, next_obs, terminated = (torch.from_numpy(x).to(self.device) for x in batch)
        with torch.no_grad():
            y = td_target(rewards, self.target_net(next_obs), terminated, self.gamma)  # eq. (4)
        q = self.eval_net(obs).gather(1, actions.unsqueeze(1)).squeeze(1)  # Q(s_j, a_j; theta)
        loss = nn.functional.mse_loss(q, y)  # eq. (5): E[(y - Q(s, a; theta))^2]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()  # eq. (6)
        self._learn_steps += 1
        return float(loss.item())

    def sync_target(self) -> None:
        if self.learner is not None:
            self.learner.sync_target()
        else:
            self.target_net.load_state_dict(self.eval_net.state_dict())

    # ---------------------------------------------------------------------------------- checkpointing

    def state_dict(self) -> dict[str, Any]:
        if self.learner is not None:
            optimizer = self.learner.optimizer_state(0, list(self.eval_net.parameters()))
        else:
            assert self.optimizer is not None
            optimizer = self.optimizer.state_dict()
        return {
            "eval_net": _copy(self.eval_net.state_dict()),
            "target_net": _copy(self.target_net.state_dict()),
            "optimizer": optimizer,
            "rng": self.rng.bit_generator.state,
            "learn_steps": self.learn_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.eval_net.load_state_dict(state["eval_net"])  # in place: on the CPU, into the learner's buffers
        self.target_net.load_state_dict(state["target_net"])
        self.rng.bit_generator.state = state["rng"]
        if self.learner is not None:
            self.learner.load_optimizer_state(0, state["optimizer"])
            self.learner.learn_steps = int(state["learn_steps"])
        else:
            assert self.optimizer is not None
            self.optimizer.load_state_dict(state["optimizer"])
            self._learn_steps = int(state["learn_steps"])


def share_memory(net: QNetwork, layers: list[Layer]) -> None:
    """Make ``net``'s parameters views of a K = 1 stack's (W (1, in, out), b (1, 1, out)) numpy buffers.

    nn.Linear holds W as (out, in): its weight becomes the transposed view, so reads, in-place writes and
    ``load_state_dict`` go straight to (and come straight from) the buffers the learner steps.
    """
    linears = [m for m in net.net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for linear, (w, b) in zip(linears, layers, strict=True):
            linear.weight.data = torch.from_numpy(w[0]).t()
            linear.bias.data = torch.from_numpy(b[0, 0])


def _copy(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state_dict of contiguous copies (not views of the learner's buffers, which go on changing)."""
    return {k: v.detach().clone(memory_format=torch.contiguous_format) for k, v in state.items()}
