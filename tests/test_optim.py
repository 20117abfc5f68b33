from __future__ import annotations

import torch

from dqn_patrol.optim import rmsprop_step, rmsprop_step_applies


def test_rmsprop_step_is_torch_rmsprop_bit_for_bit():
    """The fast step agrees with torch.optim.RMSprop on zeros, subnormals and ordinary gradients."""
    torch.manual_seed(0)
    shapes = [(3, 7, 5), (3, 1, 5)]
    ours = [torch.nn.Parameter(torch.randn(s)) for s in shapes]
    theirs = {foreach: [torch.nn.Parameter(p.detach().clone()) for p in ours] for foreach in (False, True)}
    opt_ours = torch.optim.RMSprop(ours, lr=0.01, alpha=0.9)
    opt_theirs = [torch.optim.RMSprop(ps, lr=0.01, alpha=0.9, foreach=f) for f, ps in theirs.items()]
    for step in range(40):
        for i, p in enumerate(ours):
            g = torch.randn(p.shape) * 10.0 ** -(step % 25)
            g[:, :2] = 0.0  # entries whose square average stays exactly 0
            g[:, -1] = 3e-20 if step < 3 else 0.0  # square averages of ~1e-40 (subnormal), decaying to 0
            p.grad = g.clone()
            for ps in theirs.values():
                ps[i].grad = g.clone()
        rmsprop_step(opt_ours)
        for opt in opt_theirs:
            opt.step()
        for ps in theirs.values():
            for p, q in zip(ours, ps, strict=True):
                assert torch.equal(p, q)


def test_rmsprop_step_state_is_torch_rmsprop_state():
    """Checkpoints written by one load into the other: the same keys and values."""
    torch.manual_seed(0)
    a = [torch.nn.Parameter(torch.randn(16, 8))]
    b = [torch.nn.Parameter(a[0].detach().clone())]
    opt_a, opt_b = (torch.optim.RMSprop(ps, lr=0.01, alpha=0.9) for ps in (a, b))
    for _ in range(5):
        g = torch.randn(16, 8) * (torch.rand(16, 8) < 0.5)
        a[0].grad, b[0].grad = g.clone(), g.clone()
        opt_a.step()
        rmsprop_step(opt_b)
    sa, sb = opt_a.state_dict()["state"][0], opt_b.state_dict()["state"][0]
    assert set(sa) == set(sb) and torch.equal(sa["square_avg"], sb["square_avg"]) and sa["step"] == sb["step"]


def test_rmsprop_step_refuses_what_it_does_not_compute():
    p = [torch.nn.Parameter(torch.zeros(3))]
    assert not rmsprop_step_applies(torch.optim.RMSprop(p, lr=0.01, momentum=0.9))
    assert not rmsprop_step_applies(torch.optim.RMSprop(p, lr=0.01, centered=True))
    assert not rmsprop_step_applies(torch.optim.Adam(p, lr=0.01))
