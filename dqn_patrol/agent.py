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

from dqn_patrol.networks import QNetwork, numpy_forward
from dqn_patrol.optim import rmsprop_step, rmsprop_step_applies
from dqn_patrol.replay import Batch

OPTIMIZERS = ("sgd", "rmsprop", "adam")


def td_target(rewards: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. (4) with Algorithm 1's terminal case: y = r for a terminal s', else r + gamma * max_a' Q'(s', a').

    ``next_q`` is Target_net's (B, A) output for s'. Only a real terminal stops bootstrapping: a truncated
    episode (the step cap) is stored with ``terminated = False``.
    """
    return rewards + gamma * (~terminated).to(rewards.dtype) * next_q.max(dim=1).values


class DQNAgent:
    """Eval_net, Target_net, the optimizer and the exploration generator of one agent."""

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
        params = self.eval_net.parameters()
        self.optimizer: torch.optim.Optimizer
        if optimizer == "sgd":  # eq. (6): plain stochastic gradient descent
            self.optimizer = torch.optim.SGD(params, lr=lr)
        elif optimizer == "rmsprop":  # the tutorial code's choice (TF defaults: decay 0.9)
            self.optimizer = torch.optim.RMSprop(params, lr=lr, alpha=0.9)
        else:
            self.optimizer = torch.optim.Adam(params, lr=lr)
        self.fast_rmsprop = rmsprop_step_applies(self.optimizer)  # the same update, minus a slow sqrt path
        self.learn_steps = 0
        # On the CPU, act through numpy views of Eval_net's weights (same maths, a fraction of the overhead).
        self._np_layers = self.eval_net.numpy_layers() if self.device.type == "cpu" else None

    # ---------------------------------------------------------------------------------------- acting

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> int:
        """a = argmax_a Q(s, a; theta) (Algorithm 1, "select optimal action")."""
        if self._np_layers is not None:
            return int(np.argmax(numpy_forward(self._np_layers, obs)))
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
        if self.learn_steps % self.replace_target_iter == 0:
            self.sync_target()  # Target_net <- Eval_net every replace_target_iter learning steps (Figure 2)
        obs = torch.from_numpy(batch.obs).to(self.device)
        actions = torch.from_numpy(batch.actions).to(self.device)
        rewards = torch.from_numpy(batch.rewards).to(self.device)
        next_obs = torch.from_numpy(batch.next_obs).to(self.device)
        terminated = torch.from_numpy(batch.terminated).to(self.device)

        with torch.no_grad():
            y = td_target(rewards, self.target_net(next_obs), terminated, self.gamma)  # eq. (4)
        q = self.eval_net(obs).gather(1, actions.unsqueeze(1)).squeeze(1)  # Q(s_j, a_j; theta)
        loss = nn.functional.mse_loss(q, y)  # eq. (5): E[(y - Q(s, a; theta))^2]

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.fast_rmsprop:
            rmsprop_step(self.optimizer)  # eq. (6): a gradient descent step on L(theta), RMSProp-scaled
        else:
            self.optimizer.step()  # eq. (6)
        self.learn_steps += 1
        return float(loss.item())

    def sync_target(self) -> None:
        self.target_net.load_state_dict(self.eval_net.state_dict())

    # ---------------------------------------------------------------------------------- checkpointing

    def state_dict(self) -> dict[str, Any]:
        return {
            "eval_net": self.eval_net.state_dict(),
            "target_net": self.target_net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "learn_steps": self.learn_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.eval_net.load_state_dict(state["eval_net"])
        self.target_net.load_state_dict(state["target_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.learn_steps = int(state["learn_steps"])
