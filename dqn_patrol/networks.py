"""Eval_net and Target_net (Figure 2): two copies of one small Q network.

The paper feeds the PTZ image and the target position to "the network" without giving its layers; the
observation here is a 5x5x3 window plus two coordinates, so a multilayer perceptron is enough. The tutorial
DQN the paper's Table 1 follows used one hidden layer of 10 units; we default to two layers of 64.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class QNetwork(nn.Module):
    """obs -> Q(s, a) for every action a."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for units in hidden:
            layers += [nn.Linear(width, units), nn.ReLU()]
            width = units
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.sizes = (obs_dim, *hidden, n_actions)  # the layer widths

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    @staticmethod
    def parameter_names(sizes: Sequence[int]) -> list[str]:
        """The ``state_dict()`` keys of a QNetwork with layer widths ``sizes``, in parameter order."""
        return [f"net.{2 * i}.{kind}" for i in range(len(sizes) - 1) for kind in ("weight", "bias")]
