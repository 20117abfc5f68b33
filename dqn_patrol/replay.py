"""Replay memory D of capacity N (Algorithm 1, line 1): one preallocated row per transition, uniform minibatches.

A transition (s_t, a_t, r_t, s_{t+1}, terminal) is stored as one float32 row

    [ s_t (obs_dim) | s_{t+1} (obs_dim) | a_t | r_t | terminal ]

so a minibatch is a single gather of B contiguous rows (one memory access each) rather than one per field; the
action (an index < 2^24) and the terminal flag (0 or 1) are exact in float32 and come back as int64 and bool.
Footprint: ``bytes_per_transition = 4 * (2 * obs_dim + 3)``; all of it is allocated and committed up front
(:func:`preallocate`), so the memory use of a run is known at its start and never grows.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np


def preallocate(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """A zeroed array whose every page is committed now.

    ``np.zeros`` only reserves address space; the OS then maps a page at its first write, which put ~50 µs of
    page faults into each step of a K = 32 batch until the memory was full. Writing the zeros here commits the
    whole footprint at construction: a memory that does not fit fails at the start, not hours into a run.
    """
    return np.full(shape, 0, dtype=dtype)


class Batch(NamedTuple):
    """A sampled minibatch (s_j, a_j, r_j, s_{j+1}, terminal_{j+1}) of Algorithm 1."""

    obs: np.ndarray  # (B, obs_dim) float32
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32
    next_obs: np.ndarray  # (B, obs_dim) float32
    terminated: np.ndarray  # (B,) bool: a real terminal; truncation is not one and stays False


FIELDS = ("obs", "next_obs", "actions", "rewards", "terminated")


def row_width(obs_dim: int) -> int:
    """Floats in one stored transition: s_t, s_{t+1}, a_t, r_t, terminal."""
    return 2 * obs_dim + 3


def field_views(rows: np.ndarray, obs_dim: int) -> dict[str, np.ndarray]:
    """Each field of transitions ``rows`` (..., row_width) as a view: obs (..., obs_dim), actions (...), etc."""
    d = obs_dim
    return {
        "obs": rows[..., :d],
        "next_obs": rows[..., d : 2 * d],
        "actions": rows[..., 2 * d],
        "rewards": rows[..., 2 * d + 1],
        "terminated": rows[..., 2 * d + 2],
    }


def unpack(rows: np.ndarray, obs_dim: int) -> Batch:
    """A Batch of the gathered transitions ``rows`` (..., row_width): views, with actions and flags converted."""
    f = field_views(rows, obs_dim)
    return Batch(f["obs"], f["actions"].astype(np.int64), f["rewards"], f["next_obs"], f["terminated"] != 0)


def sample_indices(uniform: np.ndarray, size: int) -> np.ndarray:
    """Slots floor(u * size) for uniforms u in [0, 1): uniform over the ``size`` filled slots, with replacement.

    A float64 u has 53 random bits, so the bias of the floor is below size / 2^53. Drawing uniforms rather than
    calling ``Generator.integers`` (7 µs a call) lets a batch of K memories draw with one cheap call each.
    """
    return (uniform * size).astype(np.intp)


class ReplayMemory:
    """A ring buffer: once full, each new transition overwrites the oldest.

    ``storage`` (a (capacity, row_width) float32 array, rows may be strided) makes the memory use an array that
    exists already instead of allocating its own: a batch of seeds keeps all their memories in one array, and
    each seed's ReplayMemory is a view of its column there.
    """

    def __init__(self, capacity: int, obs_dim: int, rng: np.random.Generator, *, storage: np.ndarray | None = None):
        if capacity < 1:
            raise ValueError(f"agent.memory_size={capacity}: must be >= 1")
        self.capacity, self.obs_dim = capacity, obs_dim
        self.rng = rng
        shape = (capacity, row_width(obs_dim))
        if storage is not None and (storage.shape != shape or storage.dtype != np.float32):
            raise ValueError(f"replay storage is {storage.dtype} {storage.shape}, expected float32 {shape}")
        self.rows = preallocate(shape, np.float32) if storage is None else storage
        f = field_views(self.rows, obs_dim)  # each field's column, for writing and inspection
        self.obs, self.next_obs, self.actions, self.rewards, self.terminated = (f[k] for k in FIELDS)
        self.pos = 0  # next slot to write
        self.size = 0

    @staticmethod
    def bytes_per_transition(obs_dim: int) -> int:
        return 4 * row_width(obs_dim)

    @property
    def nbytes(self) -> int:
        return int(self.rows.nbytes)  # what the array holds (a batch's column: this memory's share of it)

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, terminated: bool) -> None:
        i = self.pos
        self.obs[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """Uniform sampling with replacement from the filled part of D."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory")
        idx = sample_indices(self.rng.random(batch_size), self.size)
        return unpack(self.rows[idx], self.obs_dim)

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        held = unpack(self.rows[:n], self.obs_dim)  # the fields in their own dtypes, as checkpoints hold them
        return {
            **{key: np.array(getattr(held, key)) for key in FIELDS},
            "pos": self.pos,
            "size": n,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        n = int(state["size"])
        if n > self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError("replay memory state does not fit this memory's capacity or observation size")
        for key in FIELDS:
            getattr(self, key)[:n] = state[key]
        self.pos, self.size = int(state["pos"]), n
        self.rng.bit_generator.state = state["rng"]
