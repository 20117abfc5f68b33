"""Eval_net and Target_net (Figure 2): two copies of one small Q network.

The paper feeds the PTZ image and the target position to "the network" without giving its layers; the
observation here is a 5x5x3 window plus two coordinates, so a multilayer perceptron is enough. The tutorial
DQN the paper's Table 1 follows used one hidden layer of 10 units; we default to two layers of 64.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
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

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W, b) of each layer as numpy arrays that share this network's memory (CPU only).

        The optimizer and ``load_state_dict`` update the parameters in place, so the views stay current. Acting
        on one observation through them skips PyTorch's per-call overhead, which is most of the cost of a
        forward pass this small (see ``make bench``).
        """
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        return [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears]


def numpy_forward(layers: list[tuple[np.ndarray, np.ndarray]], obs: np.ndarray) -> np.ndarray:
    """The same MLP as :class:`QNetwork` on one observation: ReLU between the layers, none after the last."""
    # A diverging network overflows here before its loss turns NaN; training reports that with the step.
    with np.errstate(over="ignore", invalid="ignore"):
        h = obs
        for w, b in layers[:-1]:
            h = np.maximum(w @ h + b, 0.0)
        w, b = layers[-1]
        return w @ h + b
