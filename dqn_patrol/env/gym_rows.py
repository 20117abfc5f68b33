"""Any registered Gymnasium env with a Box observation and Discrete actions, as the training loop's rows.

Each seed trains on its own env (:class:`GymSeedEnv`); :class:`GymRows` steps them one after another behind the
interface the loop reads from the patrol env's rows (observe, step, ended, episode_steps, reset, state, keep).

Exact resume without pickling: a Gymnasium env is a function of its seed and the actions taken (its randomness
is its ``np_random``). So a seed's env state is where its episode began (the first reset's seed, or
``np_random``'s generator state just before a later reset) and the actions since; a resumed run rebuilds the
env by replaying them, and refuses one that does not come back to the observation saved.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from dqn_patrol.env.checks import SettingError

EVAL_SEED = 2**31  # evaluation episode i starts from reset(seed=EVAL_SEED + i): above the usual training seeds


def missing(err: Exception) -> str:
    """The first line of Gymnasium's DependencyNotInstalled, and where it names the classic extra's pygame or Box2D,
    this project's way to install them: Gymnasium's hint is `pip install "gymnasium[...]"`, but the .venv that
    make builds has no pip, and `make install-classic` trains nothing (`make classic` trains for hours)."""
    first = str(err).splitlines()[0] if str(err) else "a dependency is missing"
    if any(name in first.lower() for name in ("pygame", "box2d")):
        return f"{first} (in this project `make install-classic` installs the classic extra: pygame and Box2D)"
    return first


def make_gym(env_id: str, render_mode: str | None = None) -> Any:
    """``gymnasium.make(env_id)``, or a one-line :class:`SettingError` (unknown id, a missing dependency, a space
    the DQN cannot take)."""
    import gymnasium
    from gymnasium import spaces

    key = "env.id"
    try:
        env = gymnasium.make(env_id, disable_env_checker=True, render_mode=render_mode)
    except gymnasium.error.DependencyNotInstalled as err:
        raise SettingError(f"{key}={env_id}: {missing(err)}") from None
    except Exception as err:  # gymnasium's own errors, and an entry point's (env.id=module:Name-v0) ImportError
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SettingError(f"{key}={env_id}: {first}") from None
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, spaces.Box) or not np.issubdtype(obs.dtype, np.number):
        env.close()
        raise SettingError(f"{key}={env_id}: its observations are {obs}; the DQN takes a Box of numbers")
    if not isinstance(act, spaces.Discrete):
        env.close()
        raise SettingError(f"{key}={env_id}: its actions are {act}; the DQN takes Discrete actions")
    return env


def check_gym(env_id: str) -> None:
    """Raise :class:`SettingError` where ``env_id`` is not an env the DQN can train on."""
    make_gym(env_id).close()


def flat(obs: Any) -> np.ndarray:
    """An observation as the replay memory stores it: float32, one row."""
    return np.asarray(obs, dtype=np.float32).reshape(-1)


class GymSeedEnv:
    """One seed's Gymnasium env, recording where its episode began and the actions since (its exact state)."""

    def __init__(self, env_id: str, seed: int) -> None:
        self.env_id, self.seed = env_id, seed
        self.env = make_gym(env_id)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.n_actions = int(self.env.action_space.n)
        self.first_action = int(self.env.action_space.start)  # Discrete(n, start): action a is start + a
        self.start: dict[str, Any] | None = None  # how this episode began: {"seed": s} or {"rng": state}
        self.actions: list[int] = []
        self.obs = np.zeros(self.obs_dim, dtype=np.float32)

    def reset(self) -> np.ndarray:
        """The next episode's first observation: the first from ``reset(seed=seed)``, later ones from np_random."""
        if self.start is None:
            self.start = {"seed": self.seed}
            obs, _ = self.env.reset(seed=self.seed)
        else:
            self.start = {"rng": self.env.unwrapped.np_random.bit_generator.state}
            obs, _ = self.env.reset()
        self.actions = []
        self.obs = flat(obs)
        return self.obs

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool]:
        obs, reward, terminated, truncated, _ = self.env.step(self.first_action + action)
        self.actions.append(action)
        self.obs = flat(obs)
        return self.obs, float(reward), bool(terminated), bool(truncated)

    @property
    def steps(self) -> int:
        return len(self.actions)

    def state_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "start": self.start,
            "actions": np.asarray(self.actions, dtype=np.int64),
            "obs": self.obs.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Rebuild the env from its episode's start and actions; a ValueError where it does not replay exactly."""
        if state["env_id"] != self.env_id:
            raise ValueError(f"the state is of env {state['env_id']}, not {self.env_id}")
        start, actions = state["start"], [int(a) for a in state["actions"]]
        self.start = start
        if start is not None:
            if "seed" in start:
                obs, _ = self.env.reset(seed=int(start["seed"]))
            else:
                self.env.reset(seed=0)  # np_random exists, then takes the saved state
                self.env.unwrapped.np_random.bit_generator.state = start["rng"]
                obs, _ = self.env.reset()
            self.obs = flat(obs)
            self.actions = []
            for a in actions:
                self.step(a)
        if not np.array_equal(self.obs, np.asarray(state["obs"], dtype=np.float32)):
            raise ValueError(f"{self.env_id} did not replay to the saved observation (is it deterministic?)")


class GymRows:
    """The seeds' :class:`GymSeedEnv` behind the rows interface of :mod:`dqn_patrol.env.vector` (no loop, no mu)."""

    def __init__(self, envs: Sequence[GymSeedEnv]) -> None:
        self.envs = list(envs)
        self.mu = 0.0  # eq. (7)'s bonus belongs to the patrol env: nothing here reads it
        self.ended: list[int] = []

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    @property
    def segment(self) -> np.ndarray:
        return np.zeros(len(self.envs), dtype=np.int64)

    def observe(self) -> np.ndarray:
        return np.stack([e.obs for e in self.envs])

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k = len(self.envs)
        obs = np.empty((k, self.envs[0].obs_dim), dtype=np.float32)
        rewards = np.empty(k)
        flags = np.zeros((3, k), dtype=bool)  # terminated, truncated, loop completed (never: no loop here)
        for j, (env, a) in enumerate(zip(self.envs, actions.tolist(), strict=True)):
            obs[j], rewards[j], flags[0, j], flags[1, j] = env.step(a)
        self.ended = np.flatnonzero(flags[0] | flags[1]).tolist()
        return obs, rewards, flags[0], flags[1], flags[2]

    def episode_steps(self, row: int) -> int:
        return self.envs[row].steps

    def reset(self, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        return np.stack([self.envs[j].reset() for j in rows])

    def state(self, row: int) -> dict[str, Any]:
        return self.envs[row].state_dict()

    def write_state(self, row: int, env: GymSeedEnv) -> None:
        if env is not self.envs[row]:
            env.load_state_dict(self.envs[row].state_dict())

    def keep(self, rows: Sequence[int]) -> None:
        self.envs = [self.envs[j] for j in rows]


class EvalPool:
    """Envs for greedy evaluation episodes, shared by every seed: episode i always starts from
    ``reset(seed=first + i)``, so an evaluation is a function of the weights alone and leaves no state behind."""

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id
        self.envs: list[Any] = []

    def run(self, act: Callable[[np.ndarray], np.ndarray], episodes: int, first: int = EVAL_SEED) -> np.ndarray:
        """The returns of ``episodes`` greedy episodes, stepped in lockstep; ``act`` maps (M, obs_dim) to M actions."""
        while len(self.envs) < episodes:
            self.envs.append(make_gym(self.env_id))
        envs = self.envs[:episodes]
        start = int(envs[0].action_space.start)
        obs = np.stack([flat(env.reset(seed=first + i)[0]) for i, env in enumerate(envs)])
        returns = np.zeros(episodes)
        running = list(range(episodes))
        while running:
            actions = act(obs[running]).tolist()
            still = []
            for i, a in zip(running, actions, strict=True):
                o, r, terminated, truncated, _ = envs[i].step(start + int(a))
                returns[i] += float(r)
                obs[i] = flat(o)
                if not (terminated or truncated):
                    still.append(i)
            running = still
        return returns
