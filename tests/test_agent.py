from __future__ import annotations

import numpy as np
import pytest
import torch

from dqn_patrol.agent import DQNAgent, td_target
from dqn_patrol.replay import Batch
from dqn_patrol.schedule import mu_at


def make_agent(**kw) -> DQNAgent:
    args = {
        "obs_dim": 4,
        "n_actions": 3,
        "hidden": [8],
        "lr": 0.01,
        "gamma": 0.9,
        "epsilon_greedy": 0.9,
        "replace_target_iter": 3,
        "optimizer": "rmsprop",
        "rng": np.random.default_rng(0),
    }
    args.update(kw)
    torch.manual_seed(0)
    return DQNAgent(**args)


def force_preference(agent: DQNAgent, action: int) -> None:
    """Dopamine-style mock: a network whose output prefers one action whatever the input."""
    with torch.no_grad():
        for p in agent.eval_net.parameters():
            p.zero_()
        agent.eval_net.net[-1].bias[action] = 1.0


def test_td_target_terminal_and_non_terminal():
    rewards = torch.tensor([1.0, 0.5, -1.0])
    next_q = torch.tensor([[2.0, 3.0], [1.0, -4.0], [7.0, 7.0]])
    terminated = torch.tensor([True, False, True])
    y = td_target(rewards, next_q, terminated, gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([1.0, 0.5 + 0.9 * 1.0, -1.0]))


def test_epsilon_greedy_is_the_probability_of_the_greedy_action():
    agent = make_agent(epsilon_greedy=0.9)
    force_preference(agent, 2)
    obs = np.zeros(4, np.float32)
    actions = np.array([agent.act(obs) for _ in range(4000)])
    # greedy with p = 0.9, plus 1/3 of the 10% random actions: P(a = 2) = 0.9 + 0.1 / 3
    assert abs((actions == 2).mean() - (0.9 + 0.1 / 3)) < 0.02
    always = make_agent(epsilon_greedy=1.0)
    force_preference(always, 1)
    assert all(always.act(obs) == 1 for _ in range(200))
    never = make_agent(epsilon_greedy=0.0)
    force_preference(never, 1)
    assert abs(np.mean([never.act(obs) == 1 for _ in range(3000)]) - 1 / 3) < 0.03


def batch(n=8, seed=0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        rng.normal(size=(n, 4)).astype(np.float32),
        rng.integers(0, 3, n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 4)).astype(np.float32),
        rng.random(n) < 0.3,
    )


def test_target_net_is_synced_every_replace_target_iter_learning_steps():
    agent = make_agent(replace_target_iter=3)

    def params(net: torch.nn.Module) -> list[torch.Tensor]:
        return [p.detach().clone() for p in net.parameters()]

    def equal(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
        return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))

    target_seen = []
    for step in range(7):
        before = params(agent.eval_net)
        agent.learn(batch(seed=step))
        target = params(agent.target_net)
        target_seen.append(target)
        if step % 3 == 0:  # learning steps 0, 3, 6 copy Eval_net (as it was) into Target_net first
            assert equal(target, before)
        else:  # in between, Target_net is frozen
            assert equal(target, target_seen[step - 1])
        assert not equal(target, params(agent.eval_net))  # Eval_net moved on with its gradient step
    assert not equal(target_seen[0], target_seen[3])


def test_learn_reduces_the_loss_on_a_fixed_batch():
    agent = make_agent(optimizer="adam", lr=0.01, replace_target_iter=10_000)
    b = batch(32, seed=1)
    losses = [agent.learn(b) for _ in range(200)]
    assert losses[-1] < 0.2 * losses[0]


def test_learn_uses_the_target_network_for_the_td_target():
    agent = make_agent(replace_target_iter=10_000, gamma=0.5)
    agent.learn(batch())  # step 0 syncs; afterwards the target net is frozen
    b = batch(4, seed=3)
    with torch.no_grad():
        next_q = agent.target_net(torch.from_numpy(b.next_obs))
        y = td_target(torch.from_numpy(b.rewards), next_q, torch.from_numpy(b.terminated), 0.5)
        q = agent.eval_net(torch.from_numpy(b.obs)).gather(1, torch.from_numpy(b.actions)[:, None]).squeeze(1)
    expected = float(((y - q) ** 2).mean())
    assert agent.learn(b) == pytest.approx(expected, rel=1e-5)


def test_mu_schedule():
    assert mu_at(0, 1e-6, 500) == 1e-6
    assert mu_at(499, 1e-6, 500) == 1e-6
    assert mu_at(500, 1e-6, 500) == 0.0
    assert mu_at(10**6, 0.5, None) == 0.5


def test_numpy_acting_matches_the_torch_forward_and_follows_updates():
    agent = make_agent(optimizer="adam")
    obs = np.random.default_rng(0).normal(size=(200, 4)).astype(np.float32)
    for step in range(3):
        with torch.no_grad():
            expected = agent.eval_net(torch.from_numpy(obs)).argmax(dim=1).numpy()
        assert [agent.greedy(o) for o in obs] == expected.tolist()
        agent.learn(batch(32, seed=step))  # in-place updates must reach the numpy views
    other = make_agent()
    other.eval_net.load_state_dict(agent.eval_net.state_dict())
    assert [other.greedy(o) for o in obs] == [agent.greedy(o) for o in obs]


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam", "sgd"])
def test_state_dict_round_trip_continues_bit_for_bit(optimizer):
    """Saved before any step and after some: the restored agent learns exactly as the original goes on."""
    for warmup in (0, 5):
        a = make_agent(optimizer=optimizer)
        for step in range(warmup):
            a.learn(batch(8, seed=step))
        b = make_agent(optimizer=optimizer, rng=np.random.default_rng(99))
        b.load_state_dict(a.state_dict())
        for step in range(6):
            assert a.learn(batch(8, seed=10 + step)) == b.learn(batch(8, seed=10 + step))
        assert a.act(np.zeros(4, np.float32)) == b.act(np.zeros(4, np.float32))


def test_numpy_update_is_autograds():
    """The CPU path (hand-written gradient, numpy optimizer) follows torch.autograd + torch.optim to rounding."""
    for optimizer in ("rmsprop", "adam", "sgd"):
        fast, ref = make_agent(optimizer=optimizer), make_agent(optimizer=optimizer, autograd=True)
        for step in range(10):
            b = batch(16, seed=step)
            assert fast.learn(b) == pytest.approx(ref.learn(b), rel=1e-4)
        for p, q in zip(fast.eval_net.parameters(), ref.eval_net.parameters(), strict=True):
            torch.testing.assert_close(p.detach(), q.detach(), rtol=1e-4, atol=1e-5)
        assert ref.state_dict()["optimizer"]["param_groups"] == fast.state_dict()["optimizer"]["param_groups"]


def test_a_checkpoint_moves_between_the_numpy_and_the_autograd_paths():
    """The CPU path saves torch.optim's format: the autograd path (used on CUDA) resumes it, and back."""
    for optimizer in ("rmsprop", "adam"):
        fast = make_agent(optimizer=optimizer)
        for step in range(5):
            fast.learn(batch(16, seed=step))
        ref = make_agent(optimizer=optimizer, autograd=True)
        ref.load_state_dict(fast.state_dict())
        back = make_agent(optimizer=optimizer)
        back.load_state_dict(ref.state_dict())
        for step in range(5, 9):
            b = batch(16, seed=step)
            loss = fast.learn(b)
            assert ref.learn(b) == pytest.approx(loss, rel=1e-4) and back.learn(b) == loss
        assert ref.learn_steps == fast.learn_steps == back.learn_steps == 9
