"""The learning step's pieces (dqn_patrol/dqn/): each against torch.autograd, and every combination of them."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch

from dqn_patrol.config import AgentConfig
from dqn_patrol.dqn import network
from dqn_patrol.dqn.learner import NUMPY, TORCH, Learner, clip_grad_norm
from dqn_patrol.dqn.losses import cross_entropy_torch, td_loss, td_loss_torch
from dqn_patrol.dqn.network import Dense, NoisyDense, backward, forward, greedy_actions
from dqn_patrol.dqn.replay import Batch
from dqn_patrol.dqn.targets import bootstrap_value, max_over_actions, project_distribution, td_target

OBS, ACTIONS = 6, 3


@pytest.fixture(autouse=True)
def one_thread():
    """As the training loop runs: on several threads torch may split a batched product another way for K agents
    than for one (other roundings), and batch = single holds on one thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def learner(cfg: AgentConfig, k: int = 2, seed: int = 0, torch_path: bool = False) -> Learner:
    """K agents of seeds seed..seed+k-1 (their weights and noise streams as a run's), on the path asked for."""
    cfg = dataclasses.replace(cfg, hidden=[8, 5], autograd=torch_path or cfg.autograd)
    rngs = [np.random.default_rng(seed + i) for i in range(k)]
    return Learner(cfg, OBS, ACTIONS, list(range(seed, seed + k)), rngs)


def agent_cfg(**kw) -> AgentConfig:
    return dataclasses.replace(AgentConfig(lr=0.01, replace_target_iter=3), **kw)


def random_batch(k: int, b: int = 8, seed: int = 0, obs: int = OBS, actions: int = ACTIONS) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        rng.normal(size=(k, b, obs)).astype(np.float32),
        rng.integers(0, actions, size=(k, b)),
        rng.normal(size=(k, b)).astype(np.float32),
        rng.normal(size=(k, b, obs)).astype(np.float32),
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
        per = td_loss_torch(e, kind, 1.0)
        loss = (per if weights is None else per * torch.from_numpy(weights[k])).mean()
        loss.backward()
        assert losses[k] == pytest.approx(loss.item(), rel=1e-6)
        np.testing.assert_allclose(grad[k], e.grad.numpy(), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("dueling", [False, True])
def test_network_forward_and_backward_are_autograds(dueling):
    """The numpy fast path's forward and backward are autograd's through the torch parts, to float32 rounding."""
    hand = learner(agent_cfg(dueling=dueling))
    assert hand.path == NUMPY
    x = np.random.default_rng(0).normal(size=(2, 5, OBS)).astype(np.float32)
    dq = np.random.default_rng(1).normal(size=(2, 5, ACTIONS)).astype(np.float32)
    hs = forward(hand.eval_layers, x, dueling)
    backward(hand.eval_layers, hs, dq, hand.grad_layers, dueling)
    theta = hand.params.clone().requires_grad_()
    q = hand.network(hand.layout.views(theta), torch.from_numpy(x))[..., 0]
    np.testing.assert_allclose(hs[-1], q.detach().numpy(), rtol=1e-5, atol=1e-6)
    (grad,) = torch.autograd.grad((q * torch.from_numpy(dq)).sum(), theta)
    np.testing.assert_allclose(hand.grads.numpy(), grad.numpy(), rtol=1e-4, atol=1e-6)


def test_dense_parts_draw_nn_linears_initial_weights():
    """A seed's initial weights are those torch.manual_seed(seed) then nn.Linear layer after layer give."""
    for dueling in (False, True):
        ours = learner(agent_cfg(dueling=dueling), k=2, seed=3)
        for row, seed in enumerate((3, 4)):
            torch.manual_seed(seed)
            sizes = [(OBS, 8), (8, 5), *([(5, 1), (5, ACTIONS)] if dueling else [(5, ACTIONS)])]
            linears = [torch.nn.Linear(i, o) for i, o in sizes]
            for part, lin in zip(ours.network.parts, linears, strict=True):
                assert isinstance(part, Dense)
                assert torch.equal(ours.views[f"{part.name}.weight"][row], lin.weight.detach().T)
                assert torch.equal(ours.views[f"{part.name}.bias"][row, 0], lin.bias.detach())


def test_a_noisy_layer_is_its_means_plus_factorised_noise():
    layer = NoisyDense("n", 4, 3, sigma0=0.5)
    g = torch.Generator().manual_seed(0)
    p = {name: t[None].clone() for (name, _), t in zip(layer.params(), layer.init(g), strict=True)}
    assert torch.equal(p["n.weight_sigma"], torch.full((1, 4, 3), 0.25))  # sigma_0 / sqrt(fan_in)
    p["n.weight_sigma"].uniform_(0, 1, generator=g)
    x = torch.randn(1, 2, 4, generator=g)
    noise = torch.randn(1, 7, generator=g)
    means = torch.bmm(x, p["n.weight_mu"]) + p["n.bias_mu"]
    assert torch.equal(layer(p, x, None), means)
    f = noise.sign() * noise.abs().sqrt()
    w = p["n.weight_mu"][0] + p["n.weight_sigma"][0] * torch.outer(f[0, :4], f[0, 4:])
    b = p["n.bias_mu"][0] + p["n.bias_sigma"][0] * f[0, 4:]
    torch.testing.assert_close(layer(p, x, noise)[0], x[0] @ w + b)


def test_c51s_projection_by_hand():
    """Bellemare et al.'s projection on a support {-1, 0, 1}: mass moves to r + d z and splits between neighbours;
    what falls outside the support stays at its end; a terminal puts everything on r."""
    z = torch.tensor([-1.0, 0.0, 1.0])
    p = torch.tensor([[0.0, 1.0, 0.0], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    r = torch.tensor([0.5, 0.0, -0.25])
    d = torch.tensor([1.0, 1.0, 0.5])
    term = torch.tensor([False, False, True])
    m = project_distribution(p, r, d, term, z, mask_terminal=True)
    torch.testing.assert_close(m, torch.tensor([[0.0, 0.5, 0.5], [0.2, 0.3, 0.5], [0.25, 0.75, 0.0]]))
    shifted = project_distribution(p[1:2], torch.tensor([3.0]), torch.tensor([0.9]), term[:1], z, True)
    torch.testing.assert_close(shifted, torch.tensor([[0.0, 0.0, 1.0]]))
    kept = project_distribution(p, r, d, term, z, mask_terminal=False)
    torch.testing.assert_close(kept[2], torch.tensor([0.225, 0.65, 0.125]))  # -0.25 + 0.5 z, split
    torch.testing.assert_close(m.sum(dim=-1), torch.ones(3))
    ce = cross_entropy_torch(torch.log(torch.tensor([[0.25, 0.25, 0.5]])), torch.tensor([[0.0, 0.5, 0.5]]))
    torch.testing.assert_close(ce, -(0.5 * torch.log(torch.tensor([0.25 * 0.5]))))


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
    ours = learner(agent_cfg())
    ours.grads.copy_(torch.from_numpy(np.random.default_rng(0).normal(size=ours.layout.size).astype(np.float32)))
    before = {name: g.clone() for name, g in ours.grad_views.items()}
    clip_grad_norm(ours.grad_views, 0.5)
    for k in range(2):
        params = [torch.nn.Parameter(torch.zeros(g[k].shape)) for g in before.values()]
        for p, g in zip(params, before.values(), strict=True):
            p.grad = g[k].clone()
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        for p, g in zip(params, ours.grad_views.values(), strict=True):
            torch.testing.assert_close(g[k], p.grad, rtol=1e-5, atol=1e-8)


# ----------------------------------------------------------------------------- every combination

COMBOS = list(
    itertools.product(
        [False, True], [False, True], ["mse", "huber"], [False, True], [None, 0.3], [None, 0.1], [True, False]
    )
)


@pytest.mark.parametrize(("double", "dueling", "loss", "weighted", "max_grad_norm", "tau", "mask_terminal"), COMBOS)
def test_every_combination_follows_autograd(double, dueling, loss, weighted, max_grad_norm, tau, mask_terminal):
    """The numpy fast path and the torch path take the same steps, to float32 rounding."""
    cfg = agent_cfg(
        double=double,
        dueling=dueling,
        loss=loss,
        max_grad_norm=max_grad_norm,
        tau=tau,
        mask_terminal=mask_terminal,
        optimizer="adam",
    )
    hand, ref = learner(cfg), learner(cfg, torch_path=True)
    assert (hand.path, ref.path) == (NUMPY, TORCH)
    rng = np.random.default_rng(7)
    for step in range(7):  # crosses two Target_net copies
        batch = random_batch(2, seed=step)
        weights = rng.random((2, 8)).astype(np.float32) if weighted else None
        a, b = hand.learn(batch, weights), ref.learn(batch, weights)
        np.testing.assert_allclose(a.losses, b.losses, rtol=2e-4, atol=1e-6)
        np.testing.assert_allclose(a.td_errors, b.td_errors, rtol=2e-4, atol=1e-5)
    torch.testing.assert_close(hand.params, ref.params, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(hand.target, ref.target, rtol=1e-4, atol=1e-5)


# Every option of the torch path alone, and their combination (Rainbow's learning step).
TORCH_ONLY = {
    "c51": {"distributional": "c51", "atoms": 11, "v_min": -3.0, "v_max": 3.0},
    "c51-dueling": {"distributional": "c51", "atoms": 11, "dueling": True},
    "noisy": {"noisy": True},
    "rainbow": {"distributional": "c51", "atoms": 11, "noisy": True, "double": True, "dueling": True},
    "autograd": {"autograd": True, "double": True},
}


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
    batch_equals_singles(cfg)


@pytest.mark.parametrize("option", list(TORCH_ONLY))
def test_on_the_torch_path_agent_k_of_a_batch_steps_as_it_does_alone_bit_for_bit(option):
    cfg = agent_cfg(max_grad_norm=0.5, **TORCH_ONLY[option])
    assert learner(cfg).path == TORCH
    batch_equals_singles(cfg)


def test_rainbow_at_the_patrol_tasks_sizes_steps_as_it_does_alone_bit_for_bit():
    """The shapes of a real run (ring30's 79 inputs, 64-64, 4 actions, 51 atoms, minibatches of 32): torch.bmm would
    round some of these products (1 x 64 by 64 x 51 when acting, 32 x 64 by 64 x 1) otherwise in a batch of K < 4
    than alone; the parts' per-agent products do not."""
    rainbow = dataclasses.replace(AgentConfig(), double=True, dueling=True, distributional="c51", noisy=True)
    scalar = dataclasses.replace(AgentConfig(), dueling=True, autograd=True)  # the torch path's Q head
    for cfg in (rainbow, dataclasses.replace(rainbow, dueling=False), scalar):
        batch_equals_singles(cfg, obs_dim=79, n_actions=4, batch_size=32, k=3)


def batch_equals_singles(
    cfg: AgentConfig, obs_dim: int = OBS, n_actions: int = ACTIONS, batch_size: int = 8, k: int = 4
) -> None:
    def make(k: int, seed: int) -> Learner:
        rngs = [np.random.default_rng(seed + i) for i in range(k)]
        if obs_dim == OBS:
            return learner(cfg, k=k, seed=seed)
        return Learner(cfg, obs_dim, n_actions, list(range(seed, seed + k)), rngs)

    batched = make(k, 0)
    singles = [make(1, j) for j in range(k)]
    rows = list(range(k))
    obs = np.random.default_rng(99).normal(size=(k, obs_dim)).astype(np.float32)
    for step in range(6):
        if step == 4:
            rows = [k - 1, 1]
            batched.keep(rows)
        batch = random_batch(k, b=batch_size, seed=step, obs=obs_dim, actions=n_actions)
        weights = np.random.default_rng(step).random((k, batch_size)).astype(np.float32)
        out = batched.learn(Batch(*(x[rows] for x in batch)), weights[rows])
        acts, q = batched.greedy(obs[rows]), batched.q(obs[rows][:, None])
        for j, i in enumerate(rows):
            alone = singles[i].learn(Batch(*(x[i : i + 1] for x in batch)), weights[i : i + 1])
            assert torch.equal(q[j], singles[i].q(obs[i : i + 1][:, None])[0])  # acting's Q values, every bit
            assert out.losses[j] == alone.losses[0]
            np.testing.assert_array_equal(out.td_errors[j], alone.td_errors[0])
            assert acts[j] == singles[i].greedy(obs[i : i + 1])[0]
    for j, i in enumerate(rows):
        mine, theirs = batched.agent_state(j), singles[i].agent_state(0)
        for name, value in mine["eval_net"].items():
            assert torch.equal(value, theirs["eval_net"][name])
        assert torch.equal(batched.noise[j], singles[i].noise[0]) if batched.noise is not None else True


def test_target_net_hard_copy_every_c_steps_and_polyak():
    hard = learner(agent_cfg(replace_target_iter=3), k=1)
    for step in range(7):  # learning steps 0, 3, 6 copy Eval_net first; the others leave Target_net alone
        params, target = hard.params.clone(), hard.target.clone()
        hard.learn(random_batch(1, seed=step))
        assert torch.equal(hard.target, params if step % 3 == 0 else target)
    soft = learner(agent_cfg(tau=0.25), k=1)
    before_t = soft.target.clone()
    soft.learn(random_batch(1))
    torch.testing.assert_close(soft.target, before_t + 0.25 * (soft.params - before_t), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam", "sgd"])
@pytest.mark.parametrize("extra", [{}, TORCH_ONLY["rainbow"]], ids=["dueling", "rainbow"])
def test_agent_state_round_trips_and_moves_between_the_paths(optimizer, extra):
    """Saved before any step and after some, the restored learner goes on bit for bit; the other path loads the
    state and goes on to rounding (a network both paths compute)."""
    for warmup in (0, 5):
        cfg = agent_cfg(optimizer=optimizer, **{"dueling": True, **extra})
        a = learner(cfg, k=1)
        for step in range(warmup):
            a.learn(random_batch(1, seed=step))
        b = learner(cfg, k=1, seed=9)
        b.load_agent_state(0, a.agent_state(0))
        other = learner(cfg, k=1, seed=5, torch_path=a.path == NUMPY)
        other.load_agent_state(0, a.agent_state(0))
        for step in range(4):
            batch = random_batch(1, seed=10 + step)
            la = a.learn(batch).losses
            assert np.array_equal(la, b.learn(batch).losses)
            if not extra:
                assert other.learn(batch).losses == pytest.approx(la, rel=1e-4)


def test_greedy_acting_matches_the_torch_forward_and_follows_updates():
    for dueling in (False, True):
        hand = learner(agent_cfg(dueling=dueling, optimizer="adam"))
        ref = learner(agent_cfg(dueling=dueling, optimizer="adam"), torch_path=True)
        obs = np.random.default_rng(0).normal(size=(2, 50, OBS)).astype(np.float32)
        for step in range(3):
            for i in range(50):
                assert hand.greedy(obs[:, i]).tolist() == ref.greedy(obs[:, i]).tolist()
                assert hand.policy(1)(obs[1, i]) == int(greedy_actions(hand.eval_layers, obs[:, i], dueling)[1])
                assert ref.policy(1)(obs[1, i]) == hand.policy(1)(obs[1, i])
            batch = random_batch(2, seed=step)
            hand.learn(batch)
            ref.learn(batch)


def test_noisy_acting_uses_the_noise_and_greedy_patrols_the_means():
    ours = learner(agent_cfg(noisy=True, noisy_sigma0=50.0), k=1)
    obs = np.random.default_rng(0).normal(size=(200, OBS)).astype(np.float32)
    noisy = [int(ours.greedy(o[None])[0]) for o in obs]
    means = [ours.policy(0)(o) for o in obs]
    q_means = ours.q(obs[None], noisy=False)[0].argmax(dim=-1).tolist()
    assert means == q_means and noisy != means
    before = ours.noise.clone()
    ours.learn(random_batch(1))
    assert not torch.equal(before, ours.noise)  # resampled at the learning step
