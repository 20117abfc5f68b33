"""The learning step's pieces (dqn_patrol/dqn/): each against torch.autograd, and every combination of them."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch

from dqn_patrol.config import AgentConfig
from dqn_patrol.dqn import network
from dqn_patrol.dqn.learner import HandLearner, TorchLearner, clip_grad_norm, make_learner
from dqn_patrol.dqn.losses import td_loss, td_loss_torch
from dqn_patrol.dqn.network import QNetwork, backward, forward, greedy_actions
from dqn_patrol.dqn.replay import Batch
from dqn_patrol.dqn.targets import bootstrap_value, max_over_actions, td_target

OBS, ACTIONS = 6, 3


def nets(k: int, dueling: bool = False, seed: int = 0) -> list[QNetwork]:
    out = []
    for i in range(k):
        torch.manual_seed(seed + i)
        out.append(QNetwork(OBS, ACTIONS, [8, 5], dueling))
    return out


def agent_cfg(**kw) -> AgentConfig:
    return dataclasses.replace(AgentConfig(lr=0.01, replace_target_iter=3), **kw)


def random_batch(k: int, b: int = 8, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        rng.normal(size=(k, b, OBS)).astype(np.float32),
        rng.integers(0, ACTIONS, size=(k, b)),
        rng.normal(size=(k, b)).astype(np.float32),
        rng.normal(size=(k, b, OBS)).astype(np.float32),
        rng.random((k, b)) < 0.3,
        np.where(rng.random((k, b)) < 0.5, 0.9, 0.81).astype(np.float32),
    )


# ------------------------------------------------------------------------------------------ pieces


def test_td_target_terminal_masking_and_discounts():
    r = np.array([1.0, 0.5, -1.0], np.float32)
    v = np.array([2.0, 4.0, 3.0], np.float32)
    d = np.array([0.9, 0.81, 0.9], np.float32)
    term = np.array([False, False, True])
    np.testing.assert_allclose(td_target(r, d, term, v, True), [1 + 0.9 * 2, 0.5 + 0.81 * 4, -1.0], rtol=1e-6)
    np.testing.assert_allclose(td_target(r, d, term, v, False), [1 + 0.9 * 2, 0.5 + 0.81 * 4, -1 + 0.9 * 3], rtol=1e-6)


def test_double_dqn_values_eval_nets_argmax_with_the_target_net():
    target = np.array([[[1.0, 5.0, 2.0], [0.0, -1.0, 3.0]]], np.float32)
    online = np.array([[[9.0, 0.0, 1.0], [0.0, 7.0, 1.0]]], np.float32)
    np.testing.assert_array_equal(bootstrap_value(target), [[5.0, 3.0]])
    np.testing.assert_array_equal(bootstrap_value(target, online), [[1.0, -1.0]])


@pytest.mark.parametrize("n_actions", [1, 2, 4, 8])
def test_max_over_actions_is_numpys_max(n_actions):
    q = np.random.default_rng(n_actions).normal(size=(3, 7, n_actions)).astype(np.float32)
    np.testing.assert_array_equal(max_over_actions(q), q.max(axis=-1))


@pytest.mark.parametrize(("kind", "weighted"), list(itertools.product(["mse", "huber"], [False, True])))
def test_loss_and_dl_dq_are_autograds(kind, weighted):
    rng = np.random.default_rng(1)
    error = (3 * rng.normal(size=(2, 16))).astype(np.float32)  # beyond the Huber delta too
    weights = rng.random((2, 16)).astype(np.float32) if weighted else None
    losses, grad = td_loss(error, kind, 1.0, weights)
    for k in range(2):
        e = torch.from_numpy(error[k]).requires_grad_()
        w = None if weights is None else torch.from_numpy(weights[k])
        loss = td_loss_torch(e, kind, 1.0, w)
        loss.backward()
        assert losses[k] == pytest.approx(loss.item(), rel=1e-6)
        np.testing.assert_allclose(grad[k], e.grad.numpy(), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("dueling", [False, True])
def test_network_forward_and_backward_are_autograds(dueling):
    nn_ = nets(2, dueling)
    learner = HandLearner(nn_, agent_cfg(dueling=dueling))
    x = np.random.default_rng(0).normal(size=(2, 5, OBS)).astype(np.float32)
    dq = np.random.default_rng(1).normal(size=(2, 5, ACTIONS)).astype(np.float32)
    hs = forward(learner.eval_layers, x, dueling)
    backward(learner.eval_layers, hs, dq, learner.grad_layers, dueling)
    for k, net in enumerate(nn_):
        q = net(torch.from_numpy(x[k]))
        np.testing.assert_allclose(hs[-1][k], q.detach().numpy(), rtol=1e-5, atol=1e-6)
        (q * torch.from_numpy(dq[k])).sum().backward()
        hand = learner.agent_state(k)  # weights in torch layout; gradients read the same way below
        assert set(hand["eval_net"]) == {name for name, _ in net.named_parameters()}
        grads = learner._tensors(learner.grads, k)
        for i, p in enumerate(linear_params(net)):
            g = grads[i].T if i % 2 == 0 else grads[i][0]
            np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-4, atol=1e-6)


def linear_params(net: QNetwork) -> list[torch.Tensor]:
    return [p for linear in net.linears() for p in (linear.weight, linear.bias)]


def test_bias_and_relu_in_torch_and_in_numpy_give_the_same_values(monkeypatch):
    """Both paths of a hidden layer's z <- relu(z + b), on values that include exact zeros, -0 and NaN."""
    rng = np.random.default_rng(0)
    z = rng.normal(size=(3, 40, 70)).astype(np.float32)
    b = rng.normal(size=(3, 1, 70)).astype(np.float32)
    z[0, :5] = -b[0]  # z + b exactly 0
    z[1, :5], b[1, 0, :3] = -0.0, -0.0
    z[2, :5] = np.nan
    out = {}
    for name, threshold in (("numpy", z.size + 1), ("torch", 1)):
        monkeypatch.setattr(network, "TORCH_ELEMENTWISE_MIN", threshold)
        out[name] = z.copy()
        network._add_bias_relu(out[name], b)
    np.testing.assert_array_equal(out["torch"], out["numpy"])  # NaN where NaN; -0 equals +0
    assert (out["numpy"] >= 0).sum() == (out["torch"] >= 0).sum() > 0.4 * z.size


def test_gradient_clipping_is_torchs_per_agent():
    learner = HandLearner(nets(2), agent_cfg())
    rng = np.random.default_rng(0)
    learner.grads[:] = rng.normal(size=learner.grads.shape).astype(np.float32)
    before = [[t.copy() for t in layer] for layer in learner.grad_layers]
    clip_grad_norm(learner.grad_layers, 0.5)
    for k in range(2):
        tensors = [t[k] for layer in before for t in layer]
        params = [torch.nn.Parameter(torch.zeros(t.shape)) for t in tensors]
        for p, t in zip(params, tensors, strict=True):
            p.grad = torch.from_numpy(t.copy())
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        clipped = [t[k] for layer in learner.grad_layers for t in layer]
        for p, t in zip(params, clipped, strict=True):
            np.testing.assert_allclose(t, p.grad.numpy(), rtol=1e-5, atol=1e-8)


# ----------------------------------------------------------------------------- every combination

COMBOS = list(
    itertools.product(
        [False, True], [False, True], ["mse", "huber"], [False, True], [None, 0.3], [None, 0.1], [True, False]
    )
)


@pytest.mark.parametrize(("double", "dueling", "loss", "weighted", "max_grad_norm", "tau", "mask_terminal"), COMBOS)
def test_every_combination_follows_autograd(double, dueling, loss, weighted, max_grad_norm, tau, mask_terminal):
    """The hand learner and its torch-autograd twin take the same steps, to float32 rounding."""
    cfg = agent_cfg(
        double=double,
        dueling=dueling,
        loss=loss,
        max_grad_norm=max_grad_norm,
        tau=tau,
        mask_terminal=mask_terminal,
        optimizer="adam",
    )
    hand, ref = HandLearner(nets(2, dueling), cfg), TorchLearner(nets(2, dueling), cfg)
    rng = np.random.default_rng(7)
    for step in range(7):  # crosses two Target_net copies
        batch = random_batch(2, seed=step)
        weights = rng.random((2, 8)).astype(np.float32) if weighted else None
        a, b = hand.learn(batch, weights), ref.learn(batch, weights)
        np.testing.assert_allclose(a.losses, b.losses, rtol=2e-4, atol=1e-6)
        np.testing.assert_allclose(a.td_errors, b.td_errors, rtol=2e-4, atol=1e-5)
    for k in range(2):
        sh, sr = hand.agent_state(k), ref.agent_state(k)
        for key in ("eval_net", "target_net"):
            for name, value in sh[key].items():
                torch.testing.assert_close(value, sr[key][name], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    ("double", "dueling", "tau", "max_grad_norm"), list(itertools.product([False, True], repeat=4))
)
@pytest.mark.parametrize("torch_from", [None, 100], ids=["default", "batch-in-torch"])
def test_agent_k_of_a_batch_steps_as_it_does_alone_bit_for_bit(
    double, dueling, tau, max_grad_norm, torch_from, monkeypatch
):
    """Agent k's numbers never depend on the others', also after agents leave the batch (keep).

    ``batch-in-torch``: the batch's first-layer activations (4 x 8 x 8 = 256 entries, 128 after ``keep``) and
    second-layer ones (160) take torch's bias and ReLU, the single agents' (64 and 40) numpy's, as a K = 32 batch
    and its single runs do at the default sizes."""
    if torch_from is not None:
        monkeypatch.setattr(network, "TORCH_ELEMENTWISE_MIN", torch_from)
    cfg = agent_cfg(
        double=double,
        dueling=dueling,
        tau=0.1 if tau else None,
        max_grad_norm=0.5 if max_grad_norm else None,
        loss="huber",
    )
    batched = HandLearner(nets(4, dueling), cfg)
    singles = [HandLearner(nets(4, dueling)[k : k + 1], cfg) for k in range(4)]
    rows = [0, 1, 2, 3]
    for step in range(6):
        if step == 4:
            rows = [3, 1]
            batched.keep(rows)
        batch = random_batch(4, seed=step)
        weights = np.random.default_rng(step).random((4, 8)).astype(np.float32)
        out = batched.learn(Batch(*(x[rows] for x in batch)), weights[rows])
        for j, k in enumerate(rows):
            alone = singles[k].learn(Batch(*(x[k : k + 1] for x in batch)), weights[k : k + 1])
            assert out.losses[j] == alone.losses[0]
            np.testing.assert_array_equal(out.td_errors[j], alone.td_errors[0])
    for j, k in enumerate(rows):
        for name, value in batched.net_state(j).items():
            assert torch.equal(value, singles[k].net_state(0)[name])


def test_target_net_hard_copy_every_c_steps_and_polyak():
    hard = HandLearner(nets(1), agent_cfg(replace_target_iter=3))
    for step in range(7):  # learning steps 0, 3, 6 copy Eval_net first; the others leave Target_net alone
        params, target = hard.params.copy(), hard.target.copy()
        hard.learn(random_batch(1, seed=step))
        np.testing.assert_array_equal(hard.target, params if step % 3 == 0 else target)
    soft = HandLearner(nets(1), agent_cfg(tau=0.25))
    before_t = soft.target.copy()
    soft.learn(random_batch(1))
    np.testing.assert_allclose(soft.target, before_t + 0.25 * (soft.params - before_t), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam", "sgd"])
def test_agent_state_round_trips_and_moves_between_hand_and_autograd(optimizer):
    """Saved before any step and after some, the restored learner goes on bit for bit; the torch twin loads the
    hand path's state (torch.optim's format) and the hand path loads it back."""
    for warmup in (0, 5):
        cfg = agent_cfg(optimizer=optimizer, dueling=True)
        a = HandLearner(nets(1, True), cfg)
        for step in range(warmup):
            a.learn(random_batch(1, seed=step))
        b = HandLearner(nets(1, True, seed=9), cfg)
        b.load_agent_state(0, a.agent_state(0))
        ref = TorchLearner(nets(1, True, seed=9), cfg)
        ref.load_agent_state(0, a.agent_state(0))
        back = HandLearner(nets(1, True, seed=5), cfg)
        back.load_agent_state(0, ref.agent_state(0))
        for step in range(4):
            batch = random_batch(1, seed=10 + step)
            la = a.learn(batch).losses
            assert np.array_equal(la, b.learn(batch).losses) and np.array_equal(la, back.learn(batch).losses)
            assert ref.learn(batch).losses == pytest.approx(la, rel=1e-4)


def test_greedy_acting_matches_the_torch_forward_and_follows_updates():
    for dueling in (False, True):
        hand = make_learner(nets(2, dueling), agent_cfg(dueling=dueling, optimizer="adam"))
        ref = make_learner(nets(2, dueling), agent_cfg(dueling=dueling, optimizer="adam", autograd=True))
        obs = np.random.default_rng(0).normal(size=(2, 50, OBS)).astype(np.float32)
        for step in range(3):
            for i in range(50):
                assert hand.greedy(obs[:, i]).tolist() == ref.greedy(obs[:, i]).tolist()
                assert hand.policy(1)(obs[1, i]) == int(greedy_actions(hand.eval_layers, obs[:, i], dueling)[1])
            batch = random_batch(2, seed=step)
            hand.learn(batch)
            ref.learn(batch)
