"""The Q network's forward pass and the gradient of eq. (5), written out by hand for K stacked networks (numpy).

K agents' networks of one shape are evaluated at once: layer l's weights are ``W`` of shape (K, in, out) and
``b`` of shape (K, 1, out), an input batch is (K, M, in), and ``np.matmul`` multiplies agent k's rows by agent
k's weights only. One agent is K = 1. The network is :class:`dqn_patrol.networks.QNetwork`:

    h_0 = s;   h_l = relu(h_{l-1} W_l + b_l)  (hidden layers);   Q(s, .) = h_{L-1} W_L + b_L

For the loss of eq. (5) on a minibatch of B transitions, L = (1/B) sum_j (Q(s_j, a_j) - y_j)^2 with y_j fixed
(eq. (4), from Target_net), the chain rule gives, layer by layer from the top:

    dL/dQ(s_j, a)  = (2/B) (Q(s_j, a_j) - y_j) if a = a_j, else 0
    dL/dW_l = h_{l-1}^T dz_l,   dL/db_l = sum_j dz_l,   dz_{l-1} = (dz_l W_l^T) * [h_{l-1} > 0]

with dz_L = dL/dQ. These are the numbers autograd produces (tests/test_backprop.py checks them against
``torch.autograd`` to float32 rounding); writing them out costs a few dozen numpy calls per learning step
instead of PyTorch's per-operation overhead, which was most of a learning step this small (``make bench``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Layer = tuple[np.ndarray, np.ndarray]  # (W (K, in, out), b (K, 1, out))


def forward(layers: Sequence[Layer], x: np.ndarray) -> list[np.ndarray]:
    """The activations [h_0 = x, h_1, ..., Q] of K stacked networks for inputs ``x`` (K, M, in)."""
    hs = [x]
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        z = np.matmul(x, w)
        z += b
        if i < last:
            np.maximum(z, 0.0, out=z)  # ReLU between layers, none after the last
        hs.append(z)
        x = z
    return hs


def q_values(layers: Sequence[Layer], x: np.ndarray) -> np.ndarray:
    """Q(s, a) for every action: (K, M, in) -> (K, M, n_actions)."""
    return forward(layers, x)[-1]


def td_target(rewards: np.ndarray, next_q: np.ndarray, terminated: np.ndarray, gamma: float) -> np.ndarray:
    """Eq. (4) with Algorithm 1's terminal case: y = r for a terminal s', else r + gamma * max_a' Q'(s', a').

    ``next_q`` is Target_net's (..., A) output for s'. Only a real terminal stops bootstrapping: a truncated
    episode (the step cap) is stored with ``terminated = False``.
    """
    return rewards + gamma * (~terminated).astype(rewards.dtype) * max_over_actions(next_q)


def max_over_actions(q: np.ndarray) -> np.ndarray:
    """max_a q[..., a]: the same numbers as ``q.max(axis=-1)``, which reduces a short last axis ~10x slower."""
    best = q[..., 0]
    for a in range(1, q.shape[-1]):
        best = np.maximum(best, q[..., a])
    return best


def td_loss_and_grads(
    layers: Sequence[Layer], grads: Sequence[Layer], obs: np.ndarray, actions: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """Each agent's loss of eq. (5), returned as (K,), and its gradient written into ``grads`` (``layers``' shapes).

    ``obs`` (K, B, in), ``actions`` (K, B) int, ``y`` (K, B) the TD targets of eq. (4).
    """
    hs = forward(layers, obs)
    q = hs[-1]
    k, batch = actions.shape
    agent, j = np.arange(k)[:, None], np.arange(batch)[None, :]
    error = q[agent, j, actions] - y  # Q(s_j, a_j; theta) - y_j
    losses = (error * error).sum(axis=1) / batch  # eq. (5), one per agent (np.mean's own arithmetic)
    dz = np.zeros_like(q)
    dz[agent, j, actions] = 2.0 / batch * error  # dL/dQ: only the action taken
    ones = np.ones((1, batch), dtype=dz.dtype)
    for i in range(len(layers) - 1, -1, -1):
        h, (gw, gb) = hs[i], grads[i]
        np.matmul(h.transpose(0, 2, 1), dz, out=gw)  # dL/dW_l = h_{l-1}^T dz_l
        np.matmul(ones, dz, out=gb)  # dL/db_l = sum over the batch (as a product: 6x faster than np.sum here)
        if i:
            w_t = np.ascontiguousarray(layers[i][0].transpose(0, 2, 1))  # W_l^T copied: the product is 1.7x faster
            dz = np.matmul(dz, w_t)  # dz_{l-1} before the ReLU mask
            dz *= h > 0  # through the ReLU: h_{l-1} > 0 exactly where its input was
    return losses
