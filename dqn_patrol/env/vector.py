"""K copies of one :class:`~dqn_patrol.env.PatrolRingEnv` stepped together with array operations.

Description
    The training loop (:mod:`dqn_patrol.run.loop`) runs K seeds in lockstep, each with its own env of one
    configuration. This class steps all K rows with a handful of fancy-indexed numpy operations instead of K
    Python calls, and reproduces every row's :class:`PatrolRingEnv` bit for bit: the same float32
    observations, the same reward floats (eq. (7) from :mod:`dqn_patrol.env.reward`), the same flags and the same
    state (:meth:`PatrolRingVectorEnv.write_state` hands a row back to a single env).

Why per-segment tables are exact
    In an env's own play (``reset()`` without a seed or options, and ``step``), the grid is a function of the
    segment alone: the map plus the cells :meth:`PatrolRingEnv._advance_segment` blocked for the targets
    already reached (``_restart_patrol`` clears them all, and segment ``s`` is only ever entered from ``s - 1``
    or from a restart). So everything a step reads from the grid is a table over (segment, cell, action):
    the cell a move leads to or -1 (``legal_move`` on that segment's grid, corner rule included), the
    move's winding crossing, whether that cell earns the bonus mu (``bonus_mask``); and the observation is a
    table over (segment, cell). The tables are built once, by a scratch copy of the env driven into each
    segment through its own ``_restart_patrol`` / ``_advance_segment`` and asked ``observe()`` on every free
    cell, so they hold exactly the single env's values, including the rule that a cell the route still needs
    ahead is never blocked. What remains per row is integer state: the robot's cell index ``r * W + c``,
    the segment, the winding numbers, the step count and the episode flags. :meth:`PatrolRingVectorEnv.step`
    updates them with the rule functions :meth:`PatrolRingEnv.step` calls (:mod:`dqn_patrol.env.rules`: the
    target reached with its winding condition, eq. (7)'s case, the episode's end and truncation, the shaping
    term), applied to all rows at once; :meth:`PatrolRingVectorEnv.reset` with the same integer arithmetic as
    :meth:`PatrolRingEnv.reset`.

What it does not reproduce
    ``reset(seed=...)`` and ``reset(options=...)`` (a restart, a chosen start cell) have no counterpart in
    :meth:`PatrolRingVectorEnv.reset`; an env that was so reset is taken over as it is (the tables cover every
    free cell). A state whose grid is not the one its segment implies (e.g. edited by hand) is refused. The
    rows share one ``mu``, as the K agents of one batch share one mu schedule. Actions must be integers (the
    single env also takes floats through ``int()``); a bad action raises before any row changes, where the
    single env has already counted the step.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from dqn_patrol.env.checks import check_mu
from dqn_patrol.env.reward import reward_table
from dqn_patrol.env.ring import PatrolRingEnv
from dqn_patrol.env.rules import COLLISION, crossing, legal_move, move_case, outcome, shaping_term

# The (segment, cell, action) table holds eq. (7)'s own case of each move (dqn_patrol.env.rules.move_case); the step
# applies the same rules as the single env to all rows (rules.outcome), then looks the reward up in reward_table(mu),
# the same table the single env reads.


@dataclass(frozen=True)
class StepTables:
    """Everything a step or a reset reads from a grid, per segment (module docstring: why this is exact).

    Arrays over ``key = segment * H * W + cell`` (cell ``r * W + c``) and the action: ``next`` the cell a move
    leads to or -1 (an obstacle, the grid's edge, a cut corner), ``cross`` its winding crossing, ``code`` eq. (7)'s
    case of the move before the target is looked at; ``potential`` Phi / mu per key (None without shaping). Per
    segment: ``grids`` and ``blocked`` (n_seg, H, W), ``start`` and ``target`` cell indices.
    """

    grids: np.ndarray
    blocked: np.ndarray
    start: np.ndarray
    target: np.ndarray
    next: np.ndarray
    cross: np.ndarray
    code: np.ndarray
    potential: np.ndarray | None
    observations: np.ndarray | None  # (keys, obs_dim) float32, when asked for
    width: int
    hw: int
    last: int  # the last segment's index
    max_episode_steps: int
    shaping: str
    gamma: float


def step_tables(env: PatrolRingEnv, observations: bool = False) -> StepTables:
    """The :class:`StepTables` of ``env``'s configuration, computed by the env's own code.

    A scratch copy of ``env`` walks through the segments as play would (``_restart_patrol``, then
    ``_advance_segment``), and every free cell and move of each segment is put to the rules the single env's step
    calls (``legal_move``, ``crossing``, ``move_case``); ``observations=True`` also asks ``observe()`` on every
    free cell (the vector env's observation table; the exact solver does not need it).
    """
    scratch = copy.deepcopy(env)
    h, w = scratch.pmap.grid.shape
    n_seg, n_act, hw = scratch.num_segments, scratch.n_actions, h * w
    scratch._restart_patrol()
    grids = np.zeros((n_seg, h, w), dtype=scratch.grid.dtype)
    blockeds = np.zeros((n_seg, h, w), dtype=bool)
    start = np.zeros(n_seg, dtype=np.intp)
    target = np.zeros(n_seg, dtype=np.intp)
    nxt_table = np.full((n_seg * hw, n_act), -1, dtype=np.intp)
    cross = np.zeros((n_seg * hw, n_act), dtype=np.int64)
    code = np.full((n_seg * hw, n_act), COLLISION, dtype=np.intp)
    obs = np.zeros((n_seg * hw, scratch.obs_dim), dtype=np.float32) if observations else None
    potential = np.zeros(n_seg * hw) if scratch.shaping != "none" else None  # Phi / mu, the env's
    hole = scratch.route.hole
    previous: np.ndarray | None = None
    for s in range(n_seg):
        if s:
            scratch._advance_segment()
        grid, bonus = scratch.grid, scratch._bonus
        grids[s], blockeds[s] = grid, scratch.blocked
        (sr, sc), (tr, tc) = scratch.segment_start, scratch.target
        start[s], target[s] = sr * w + sc, tr * w + tc
        if potential is not None and scratch._potential is not None:
            potential[s * hw : (s + 1) * hw] = scratch._potential.ravel()
        free = np.argwhere(grid == 0).tolist()  # the cells a robot can stand on in segment s
        if obs is not None:
            for r, c in free:
                scratch._place((r, c))
                obs[s * hw + r * w + c] = scratch.observe()
        if previous is None:
            todo = free
        else:
            # A move reads the cells one step round its source (legal_move) and its case the bonus of its
            # destination, which reads the cells one step round that: a cell the segment blocked changes only the
            # moves of cells within two steps of it. The others are the previous segment's, shifted by one segment.
            rows = slice(s * hw, (s + 1) * hw)
            nxt_table[rows], cross[rows], code[rows] = (x[(s - 1) * hw : s * hw] for x in (nxt_table, cross, code))
            changed = np.pad(grid != previous, 2)
            near = np.zeros_like(grid, dtype=bool)
            for dr in range(5):
                for dc in range(5):
                    near |= changed[dr : dr + h, dc : dc + w]
            near_free = near & (grid == 0)
            todo = np.argwhere(near_free).tolist()
            gone = np.flatnonzero((near & (grid != 0)).ravel()) + s * hw  # cells that became obstacles: no moves
            nxt_table[gone], cross[gone], code[gone] = -1, 0, COLLISION
        for r, c in todo:
            key = s * hw + r * w + c
            for a, move in enumerate(scratch.moves):
                nxt = legal_move(grid, (r, c), move)
                if nxt is None:
                    nxt_table[key, a], cross[key, a], code[key, a] = -1, 0, COLLISION
                    continue
                nxt_table[key, a] = nxt[0] * w + nxt[1]
                cross[key, a] = crossing((r, c), nxt, hole)
                code[key, a] = move_case(False, bool(bonus[nxt]))
        previous = grid.copy()
    return StepTables(
        grids, blockeds, start, target, nxt_table, cross, code, potential, obs, w, hw, n_seg - 1,
        scratch.max_episode_steps, scratch.shaping, scratch.gamma,
    )  # fmt: skip


class Move(NamedTuple):
    """What :func:`transition` computes for each row: the robot's cell and winding after the move, eq. (7)'s reward
    (plus the shaping term) and the flags of :func:`dqn_patrol.env.rules.outcome`."""

    pos: np.ndarray
    winding: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    loop_completed: np.ndarray
    advance: np.ndarray


def transition(
    t: StepTables,
    lut: np.ndarray,
    mu: float,
    segment: np.ndarray,
    pos: np.ndarray,
    winding: np.ndarray,
    steps: np.ndarray | int,
    actions: np.ndarray,
) -> Move:
    """``PatrolRingEnv.step`` for rows in the given states, changing none: the vector env's step, and the exact
    solver's model (:mod:`dqn_patrol.optimum`).

    Args:
        t: the configuration's tables; ``lut`` eq. (7)'s ``reward_table`` of the rows' mu (of 0 with shaping), and
            ``mu`` the shaping term's scale.
        segment, pos, winding: each row's segment, cell index ``r * W + c`` and winding number before the move.
        steps: the episode's steps, this move included (the step cap's count).
        actions: integer actions, indexing the env's moves.
    """
    key = segment * t.hw + pos
    nxt = t.next[key, actions]
    collision = nxt < 0
    winding = winding + t.cross[key, actions]  # 0 for an illegal move: the single env adds nothing then
    pos = np.where(collision, pos, nxt)
    # The single env's rules (dqn_patrol.env.rules), on all rows; nxt = -1 never equals a target.
    _, code, terminated, truncated, loop_done, advance = outcome(
        collision,
        nxt == t.target[segment],
        t.code[key, actions],
        segment,
        t.last,
        winding,
        steps,
        t.max_episode_steps,
    )
    rewards = lut[code]
    if t.potential is not None:  # the env's gamma Phi(s') - Phi(s), in the same float64 operations
        phi0, phi1 = t.potential[key], t.potential[segment * t.hw + pos]
        rewards = rewards + shaping_term(mu, t.gamma, phi0, phi1, terminated)
    return Move(pos, winding, rewards, terminated, truncated, loop_done, advance)


def _config_mismatch(env: PatrolRingEnv, ref: PatrolRingEnv) -> str | None:
    """What differs between two envs' configurations (None if nothing): the tables are valid for one only."""
    if not isinstance(env, PatrolRingEnv):
        return f"not a PatrolRingEnv but {type(env).__name__}"
    if env.pmap.grid.shape != ref.pmap.grid.shape or not np.array_equal(env.pmap.grid, ref.pmap.grid):
        return "another map grid"
    if env.pmap.start != ref.pmap.start:
        return "another start cell"
    if env.route != ref.route:
        return "another route (segments, waypoints or action set)"
    checks = {
        "shaping": (env.shaping, ref.shaping),
        "gamma": (env.gamma, ref.gamma),
        "moves": (env.moves, ref.moves),
        "view_size": (env.view_size, ref.view_size),
        "observation": (env.observation_kind, ref.observation_kind),
        "max_episode_steps": (env.max_episode_steps, ref.max_episode_steps),
    }
    for name, (a, b) in checks.items():
        if a != b:
            return f"{name}={a!r}, not {b!r}"
    return None


class PatrolRingVectorEnv:
    """K rows, each a :class:`PatrolRingEnv` of one shared configuration, stepped in lockstep.

    Args:
        envs: the envs to take over, one per row, in row order. They must share one configuration (map
            grid, start, route, moves, view size, observation kind, ``max_episode_steps``) and one ``mu``;
            each row starts from its env's *current* state (``state_dict()``), mid-episode or not. The envs
            themselves are not touched afterwards: use :meth:`write_state` to copy a row back into one.

    Raises:
        ValueError: if the configurations or the mus differ, or an env's grid (or blocked cells) is not the
            one its segment implies, or its robot is not on a free cell.

    Attributes:
        mu: the bonus of eq. (7) paid by every row (settable, as ``PatrolRingEnv.mu``).
        obs_dim, n_actions, num_segments: as the single env's.
    """

    def __init__(self, envs: Sequence[PatrolRingEnv]) -> None:
        if not envs:
            raise ValueError("PatrolRingVectorEnv needs at least one env")
        ref = envs[0]
        for k, env in enumerate(envs):
            why = _config_mismatch(env, ref)
            if why is not None:
                raise ValueError(f"env {k} has a configuration other than env 0's: {why}")
            if env.mu != ref.mu:
                raise ValueError(f"env {k} has mu={env.mu}, env 0 mu={ref.mu}: the rows share one mu")
        self.obs_dim, self.n_actions, self.num_segments = ref.obs_dim, ref.n_actions, ref.num_segments
        self.max_episode_steps = ref.max_episode_steps
        # A scratch copy, so the caller's envs keep their state; it is also the configuration write_state checks.
        self._ref = copy.deepcopy(ref)
        self.tables = step_tables(self._ref, observations=True)
        t = self.tables
        self._w, self._hw, self._last = t.width, t.hw, t.last
        self._grids, self._blockeds, self._start, self._target = t.grids, t.blocked, t.start, t.target
        assert t.observations is not None
        self._obs = t.observations
        self.shaping, self.gamma = t.shaping, t.gamma
        self.mu = ref.mu

        n = len(envs)
        self._pos = np.zeros(n, dtype=np.intp)  # cell index r * W + c
        self._seg = np.zeros(n, dtype=np.intp)
        self._winding = np.zeros(n, dtype=np.int64)
        self._seg_winding = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._reached = np.zeros(n, dtype=bool)
        self._loop_done = np.zeros(n, dtype=bool)
        self._terminated = np.zeros(n, dtype=bool)
        self.ended: list[int] = []  # the rows whose episode ended at the last step (terminated or truncated)
        for k, env in enumerate(envs):
            self._read_state(k, env.state_dict())

    # ------------------------------------------------------------------------------------------ tables

    def _read_state(self, row: int, state: dict[str, Any]) -> None:
        seg = int(state["segment"])
        if not 0 <= seg < self.num_segments:
            raise ValueError(f"env {row}: segment {seg} outside 0..{self.num_segments - 1}")
        if not (
            np.array_equal(state["grid"], self._grids[seg]) and np.array_equal(state["blocked"], self._blockeds[seg])
        ):
            raise ValueError(f"env {row}: its grid is not the one segment {seg} implies (edited or loaded by hand?)")
        r, c = (int(v) for v in state["pos"])
        h, w = self._grids[seg].shape
        if not (0 <= r < h and 0 <= c < w) or self._grids[seg][r, c]:
            raise ValueError(f"env {row}: the robot at {(r, c)} is not on a free cell")
        if state["reached"] and seg == self._last:
            # The single env's reset would advance past the last segment (and fail there).
            raise ValueError(f"env {row}: 'reached' set on the last segment, where only loop_done can be")
        self._pos[row], self._seg[row] = r * w + c, seg
        self._winding[row], self._seg_winding[row] = int(state["winding"]), int(state["seg_winding"])
        self._steps[row] = int(state["steps"])
        self._reached[row], self._loop_done[row] = bool(state["reached"]), bool(state["loop_done"])
        self._terminated[row] = bool(state["terminated"])

    # -------------------------------------------------------------------------------------------- API

    @property
    def mu(self) -> float:
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        self._mu = check_mu(value)  # refused as the env refuses it
        self._lut = reward_table(self._mu if self.shaping == "none" else 0.0)  # with shaping, mu scales Phi

    @property
    def num_envs(self) -> int:
        """The number of rows now (after :meth:`keep`, fewer than were built)."""
        return len(self._pos)

    def __len__(self) -> int:
        return self.num_envs

    @property
    def segment(self) -> np.ndarray:
        """(K,) int: every row's current segment, as ``PatrolRingEnv.segment`` (a copy)."""
        return self._seg.copy()

    def observe(self) -> np.ndarray:
        """(K, obs_dim) float32: every row's ``PatrolRingEnv.observe()``."""
        return self._obs[self._seg * self._hw + self._pos]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One ``PatrolRingEnv.step`` for every row.

        Args:
            actions: (K,) integer actions, indexing ``moves`` as the single env does.

        Returns:
            ``(obs, rewards, terminated, truncated, loop_completed)``: (K, obs_dim) float32, (K,) float64 and
            three (K,) bool arrays; ``loop_completed`` is the single env's ``info["loop_completed"]``.

        Raises:
            RuntimeError: if some row has terminated and was not reset since (as the single env).
        """
        if self._terminated.any():
            rows = np.flatnonzero(self._terminated).tolist()
            raise RuntimeError(f"step() after the episode terminated in rows {rows}: call reset(rows) first")
        a = np.asarray(actions)
        if a.shape != self._pos.shape:
            raise ValueError(f"step() takes {self.num_envs} actions, got an array of shape {a.shape}")
        seg = self._seg
        # (key, a) fancy indexing inside: negative or too large actions wrap or raise as moves[int(action)] does.
        move = transition(self.tables, self._lut, self._mu, seg, self._pos, self._winding, self._steps + 1, a)
        self._pos, self._winding, self._steps = move.pos, move.winding, self._steps + 1
        self._reached, self._loop_done, self._terminated = move.advance, move.loop_completed, move.terminated
        rewards, terminated, truncated, loop_done = move.reward, move.terminated, move.truncated, move.loop_completed
        ended = terminated | truncated
        self.ended = np.flatnonzero(ended).tolist() if ended.any() else []
        obs = self._obs[seg * self._hw + self._pos]
        return obs, rewards, terminated.copy(), truncated, loop_done.copy()

    def episode_steps(self, row: int) -> int:
        """Steps row ``row`` has taken in its episode (``PatrolRingEnv``'s own count)."""
        return int(self._steps[row])

    def reset(self, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        """``PatrolRingEnv.reset()`` (no seed, no options) for the given rows.

        After a completed loop the patrol restarts; after a reached target the next segment starts there (its
        cell blocked behind is in the tables already); otherwise the current segment restarts at its start.

        Args:
            rows: integer row indices (a repeated row is reset once, which is what resetting it twice gives).

        Returns:
            (len(rows), obs_dim) float32: those rows' first observations.
        """
        rows = np.asarray(rows, dtype=np.intp)
        done, reached, winding = self._loop_done[rows], self._reached[rows], self._winding[rows]
        advance = reached & ~done
        seg = np.where(done, 0, self._seg[rows] + advance)
        # _advance_segment keeps the winding reached so far; _restart_patrol starts from 0.
        seg_winding = np.where(done, 0, np.where(advance, winding, self._seg_winding[rows]))
        pos = self._start[seg]
        self._seg[rows], self._seg_winding[rows], self._winding[rows] = seg, seg_winding, seg_winding
        self._pos[rows], self._steps[rows] = pos, 0
        self._reached[rows] = self._loop_done[rows] = self._terminated[rows] = False
        return self._obs[seg * self._hw + pos]

    def state(self, row: int) -> dict[str, Any]:
        """Row ``row``'s state as ``PatrolRingEnv.state_dict()`` gives it after the same play."""
        seg, pos = int(self._seg[row]), int(self._pos[row])
        return {
            "segment": seg,
            "grid": self._grids[seg].copy(),
            "blocked": self._blockeds[seg].copy(),
            "seg_winding": int(self._seg_winding[row]),
            "reached": bool(self._reached[row]),
            "loop_done": bool(self._loop_done[row]),
            "pos": divmod(pos, self._w),
            "winding": int(self._winding[row]),
            "steps": int(self._steps[row]),
            "terminated": bool(self._terminated[row]),
            "mu": self.mu,
        }

    def write_state(self, row: int, env: PatrolRingEnv) -> None:
        """Load row ``row``'s state into ``env`` (one of this configuration), as its own play would leave it."""
        why = _config_mismatch(env, self._ref)
        if why is not None:
            raise ValueError(f"write_state into an env of another configuration: {why}")
        env.load_state_dict(self.state(row))

    def keep(self, rows: Sequence[int]) -> None:
        """Keep only ``rows``, in that order (the batch drops agents that stopped)."""
        idx = np.asarray(rows, dtype=np.intp)
        for name in ("_pos", "_seg", "_winding", "_seg_winding", "_steps", "_reached", "_loop_done", "_terminated"):
            setattr(self, name, getattr(self, name)[idx])


class SingleEnvRows:
    """One :class:`PatrolRingEnv` behind the vector API (K = 1): the training loop's rows when one seed trains.

    It steps the env itself, which for one row is several times cheaper than a row of the table lookups, and
    gives what :class:`PatrolRingVectorEnv` gives for that env (tests/test_vector_env.py holds the two equal).
    """

    def __init__(self, env: PatrolRingEnv) -> None:
        self.env = env
        self.obs_dim, self.n_actions, self.num_segments = env.obs_dim, env.n_actions, env.num_segments
        # step()'s outputs, refilled in place: valid until the next step, which is all the training loop needs.
        self._reward = np.zeros(1)
        self._flags = np.zeros((3, 1), dtype=bool)  # terminated, truncated, loop completed
        self.ended: list[int] = []  # [0] when the episode ended at the last step

    @property
    def mu(self) -> float:
        return self.env.mu

    @mu.setter
    def mu(self, value: float) -> None:
        self.env.mu = float(value)

    @property
    def num_envs(self) -> int:
        return 1

    @property
    def segment(self) -> np.ndarray:
        return np.array([self.env.segment])

    def observe(self) -> np.ndarray:
        return self.env.observe()[None]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, info = self.env.step(int(actions[0]))
        self._reward[0] = reward
        flags = self._flags
        flags[0, 0], flags[1, 0], flags[2, 0] = terminated, truncated, info["loop_completed"]
        self.ended = [0] if terminated or truncated else []
        return obs[None], self._reward, flags[0], flags[1], flags[2]

    def episode_steps(self, row: int) -> int:
        return self.env._steps

    def reset(self, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        return self.env.reset()[0][None]

    def state(self, row: int) -> dict[str, Any]:
        return self.env.state_dict()

    def write_state(self, row: int, env: PatrolRingEnv) -> None:
        if env is not self.env:
            env.load_state_dict(self.env.state_dict())

    def keep(self, rows: Sequence[int]) -> None:
        if list(rows) not in ([], [0]):
            raise ValueError(f"SingleEnvRows has one row, cannot keep {list(rows)}")


def env_rows(envs: Sequence[PatrolRingEnv]) -> PatrolRingVectorEnv | SingleEnvRows:
    """The K envs of a training batch as rows of one vector API."""
    return SingleEnvRows(envs[0]) if len(envs) == 1 else PatrolRingVectorEnv(envs)
