from __future__ import annotations

import numpy as np
import pytest

from dqn_patrol.replay import Batch, ReplayMemory, sample_indices


def fill(mem: ReplayMemory, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        mem.add(np.full(3, i, np.float32), i % 4, float(i), np.full(3, i + 1, np.float32), i % 2 == 0)


def test_shapes_dtypes_and_footprint():
    mem = ReplayMemory(10, 3, np.random.default_rng(0))
    fill(mem, 5)
    batch = mem.sample(8)
    assert isinstance(batch, Batch)
    assert batch.obs.shape == batch.next_obs.shape == (8, 3) and batch.obs.dtype == np.float32
    assert batch.actions.shape == (8,) and batch.actions.dtype == np.int64
    assert batch.rewards.dtype == np.float32 and batch.terminated.dtype == bool
    assert ReplayMemory.bytes_per_transition(3) == 4 * (2 * 3 + 3)  # s, s', a, r, terminal as float32
    assert mem.nbytes == 10 * ReplayMemory.bytes_per_transition(3)  # preallocated, whatever is stored


def test_wrap_around_overwrites_the_oldest():
    mem = ReplayMemory(4, 3, np.random.default_rng(0))
    fill(mem, 6)
    assert len(mem) == 4 and mem.pos == 2
    assert sorted(mem.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0]
    assert mem.obs[0, 0] == 4 and mem.next_obs[0, 0] == 5  # slot 0 holds transition 4, fields aligned


def test_samples_only_filled_slots_and_keeps_fields_aligned():
    mem = ReplayMemory(100, 3, np.random.default_rng(1))
    fill(mem, 7)
    batch = mem.sample(500)
    assert set(batch.rewards.tolist()) == set(map(float, range(7)))  # uniform over all 7, none empty
    np.testing.assert_array_equal(batch.obs[:, 0], batch.rewards)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.rewards + 1)
    np.testing.assert_array_equal(batch.terminated, batch.rewards % 2 == 0)


def test_sampling_is_seeded_and_state_round_trips():
    a, b = ReplayMemory(20, 3, np.random.default_rng(5)), ReplayMemory(20, 3, np.random.default_rng(5))
    fill(a, 25)
    fill(b, 25)
    np.testing.assert_array_equal(a.sample(16).rewards, b.sample(16).rewards)
    c = ReplayMemory(20, 3, np.random.default_rng(9))
    state = a.state_dict()
    assert state["actions"].dtype == np.int64 and state["terminated"].dtype == bool  # the checkpoint's fields
    c.load_state_dict(state)
    assert c.pos == a.pos and len(c) == len(a)
    np.testing.assert_array_equal(c.obs, a.obs)
    np.testing.assert_array_equal(c.sample(16).rewards, a.sample(16).rewards)  # the sampling stream too


def test_empty_and_bad_capacity():
    with pytest.raises(ValueError):
        ReplayMemory(10, 3, np.random.default_rng(0)).sample(1)
    with pytest.raises(ValueError, match="memory_size"):
        ReplayMemory(0, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="expected float32"):  # storage that is not rows of this shape
        ReplayMemory(10, 3, np.random.default_rng(0), storage=np.zeros((10, 8), np.float32))


@pytest.mark.parametrize("size", [1, 2, 3, 7, 1024, 20000, 2**31 - 1, 2**40])
def test_sample_indices_stay_inside_the_filled_slots(size):
    """floor(u * size) for the extreme uniforms 0 and the largest float64 below 1: slots 0 and size - 1."""
    extremes = np.array([0.0, np.nextafter(1.0, 0.0)])
    assert sample_indices(extremes, size).tolist() == [0, size - 1]
