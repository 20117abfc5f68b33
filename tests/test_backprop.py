"""The hand-written forward pass and gradient of eq. (5) (dqn_patrol/backprop.py) against torch.autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dqn_patrol.backprop import max_over_actions, td_loss_and_grads, td_target
from dqn_patrol.learner import StackedLearner
from dqn_patrol.networks import QNetwork


def test_td_target_terminal_and_non_terminal():
    rewards = np.array([1.0, 0.5, -1.0], np.float32)
    next_q = np.array([[2.0, 3.0], [1.0, -4.0], [7.0, 7.0]], np.float32)
    terminated = np.array([True, False, True])
    np.testing.assert_allclose(td_target(rewards, next_q, terminated, 0.9), [1.0, 0.5 + 0.9 * 1.0, -1.0])


@pytest.mark.parametrize("n_actions", [1, 2, 4, 7])
def test_max_over_actions_is_numpys_max(n_actions: int) -> None:
    q = np.random.default_rng(n_actions).standard_normal((3, 5, n_actions)).astype(np.float32)
    q[0, 0, -1] = np.inf
    q[1, 2, 0] = np.nan  # a diverged net: the NaN must reach y, as with q.max, so the loss reports it
    q[2, 3, :] = -np.inf
    got, want = max_over_actions(q), q.max(axis=-1)
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_array_equal(got, want)  # NaNs in the same places, every other entry identical


def test_loss_and_gradient_are_autograds():
    """K = 3 networks (two hidden layers, dead ReLUs included), each on its own batch: loss and every gradient."""
    torch.manual_seed(0)
    k, b, sizes = 3, 16, (7, 9, 6, 4)
    nets = [QNetwork(sizes[0], sizes[-1], sizes[1:-1]) for _ in range(k)]
    learner = StackedLearner(nets, optimizer="sgd", lr=0.0, gamma=0.9, replace_target_iter=1)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(k, b, sizes[0])).astype(np.float32)
    actions = rng.integers(0, sizes[-1], size=(k, b))
    y = rng.normal(size=(k, b)).astype(np.float32)
    losses = td_loss_and_grads(learner.eval_layers, learner.grad_layers, obs, actions, y)
    for row, net in enumerate(nets):
        q = net(torch.from_numpy(obs[row])).gather(1, torch.from_numpy(actions[row])[:, None]).squeeze(1)
        loss = torch.nn.functional.mse_loss(q, torch.from_numpy(y[row]))
        net.zero_grad()
        loss.backward()
        assert abs(losses[row] - loss.item()) <= 1e-6 * loss.item()
        ours = [t[row] for layer in learner.grad_layers for t in layer]  # W (in, out), b (1, out)
        for p, g in zip(net.parameters(), ours, strict=True):
            expected = p.grad.numpy()
            got = g.T if expected.ndim == 2 else g[0]
            np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-7)
            assert np.any(got != 0)
