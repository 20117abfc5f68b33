"""Replay memory D of capacity N (Algorithm 1, line 1), preallocated numpy arrays, uniform minibatches.

Footprint: ``bytes_per_transition = 2 * obs_dim * 4 + 8 + 4 + 1`` (obs and next obs as float32, action as
int64, reward as float32, terminal flag as bool); all of it is allocated and committed up front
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


class ReplayMemory:
    """A ring buffer: once full, each new transition overwrites the oldest.

    ``storage`` (one array per field of :data:`FIELDS`, ``capacity`` rows each) makes the memory use arrays that
    exist already instead of allocating its own: a batch of seeds keeps all their memories in one array per
    field, and each seed's ReplayMemory is a view of its column there.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        rng: np.random.Generator,
        *,
        storage: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"agent.memory_size={capacity}: must be >= 1")
        self.capacity = capacity
        self.rng = rng
        if storage is None:
            storage = {
                "obs": preallocate((capacity, obs_dim), np.float32),
                "next_obs": preallocate((capacity, obs_dim), np.float32),
                "actions": preallocate((capacity,), np.int64),
                "rewards": preallocate((capacity,), np.float32),
                "terminated": preallocate((capacity,), bool),
            }
        self.obs, self.next_obs, self.actions, self.rewards, self.terminated = (storage[k] for k in FIELDS)
        self.pos = 0  # next slot to write
        self.size = 0

    @staticmethod
    def bytes_per_transition(obs_dim: int) -> int:
        return 2 * obs_dim * 4 + 8 + 4 + 1

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.obs, self.next_obs, self.actions, self.rewards, self.terminated))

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
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.terminated[idx])

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        return {
            "obs": self.obs[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "actions": self.actions[:n].copy(),
            "rewards": self.rewards[:n].copy(),
            "terminated": self.terminated[:n].copy(),
            "pos": self.pos,
            "size": n,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = int(state["size"])
        if n > self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError("replay memory state does not fit this memory's capacity or observation size")
        for key in FIELDS:
            getattr(self, key)[:n] = state[key]
        self.pos, self.size = int(state["pos"]), n
        self.rng.bit_generator.state = state["rng"]
