"""The hand-written optimizers of eq. (6) (dqn_patrol/dqn/optim.py) against torch.optim."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dqn_patrol.dqn.optim import FLOAT32_TINY, OPTIMIZERS, make_optimizer, read_torch_state_dict, torch_state_dict


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_each_step_is_torch_optims_step(name):
    """Same hyperparameters, same gradients (incl. zeros and subnormal square averages): the same parameters."""
    torch.set_flush_denormal(False)
    rng = np.random.default_rng(0)
    theta = rng.normal(size=40).astype(np.float32)
    ours = make_optimizer(name, 0.01, theta.size)
    p = torch.nn.Parameter(torch.from_numpy(theta.copy()))
    theirs = ours.torch_optimizer([p])
    for step in range(60):
        g = (rng.normal(size=40) * 10.0 ** -(step % 20)).astype(np.float32)
        g[:5] = 0.0  # square averages that stay exactly 0
        g[5:8] = 3e-20 if step < 3 else 0.0  # square averages of ~1e-40 (subnormal), decaying to 0
        ours.step(theta, g)
        p.grad = torch.from_numpy(g.copy())
        theirs.step()
        np.testing.assert_array_equal(theta, p.detach().numpy())  # the same kernels: bit for bit
    assert ours.steps == 60


def test_rmsprop_clamp_changes_no_update():
    """sqrt(max(v, tiny)) + eps == sqrt(v) + eps in float32 for every v in [0, tiny]: the clamp is exact."""
    v = np.array([0.0, 1e-45, 1e-40, FLOAT32_TINY / 2, FLOAT32_TINY], dtype=np.float32)
    eps = np.float32(1e-8)
    assert np.array_equal(np.sqrt(np.maximum(v, FLOAT32_TINY)) + eps, np.sqrt(v) + eps)


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_state_round_trips_through_torch_format(name):
    """A checkpoint written by one path loads into the other: torch.optim's own state_dict() format."""
    rng = np.random.default_rng(1)
    params = [torch.nn.Parameter(torch.zeros(3, 2)), torch.nn.Parameter(torch.zeros(3))]
    ours = make_optimizer(name, 0.01, 9)
    theta = np.zeros(9, np.float32)
    for _ in range(4):
        ours.step(theta, rng.normal(size=9).astype(np.float32))
    buffers = {key: [ours.state[key][:6].reshape(3, 2), ours.state[key][6:]] for key in ours.buffers}
    sd = torch_state_dict(ours, params, buffers)
    theirs = ours.torch_optimizer(params)
    theirs.load_state_dict(sd)  # torch accepts it
    assert theirs.state_dict()["param_groups"] == sd["param_groups"]
    steps, back = read_torch_state_dict(ours, theirs.state_dict(), 2)
    assert steps == (4 if ours.buffers else 0)
    for key in ours.buffers:
        np.testing.assert_array_equal(np.concatenate([t.numpy().ravel() for t in back[key]]), ours.state[key])
    with pytest.raises(ValueError, match="expected 1 of 3 parameters"):
        read_torch_state_dict(ours, sd, 3)


def test_keep_selects_entries():
    opt = make_optimizer("adam", 0.01, 6)
    opt.step(np.zeros(6, np.float32), np.arange(6, dtype=np.float32))
    before = {k: v.copy() for k, v in opt.state.items()}
    opt.keep(np.array([4, 1]))
    for key, value in opt.state.items():
        np.testing.assert_array_equal(value, before[key][[4, 1]])


def test_unknown_optimizer_is_refused():
    with pytest.raises(ValueError, match=r"agent\.optimizer='lbfgs': allowed sgd, rmsprop, adam"):
        make_optimizer("lbfgs", 0.01, 3)
