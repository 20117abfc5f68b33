"""The exact optimum of the patrol task: value iteration of the env's own MDP, and the bonus at which it loiters.

The env is finite and deterministic, so Q* can be computed instead of learned. The MDP is the one DQN learns
(Algorithm 1): an episode is one segment, ended by reaching its target (+1, eq. (7)) or by a collision (-1), so
the value of a state is the discounted return up to the end of its segment's episode. A state is what the env
tracks: the segment, the robot's cell and its winding number round the core. The winding enters the rules only
through the last target, S, which counts once the robot has gone round (``rules.target_reached``), so a segment
before the last has one state per free cell and the last one a state per (cell, winding in -B..B).

Built from the env's own transition rules: :func:`dqn_patrol.env.vector.step_tables` (the env's code, walked
through its segments) and :func:`dqn_patrol.env.vector.transition` (the vector env's step) give every state's
next state, reward and termination. The discounted problem without the step cap (``max_episode_steps``,
a truncation that Algorithm 1 bootstraps through) is the ground truth; ``horizon=N`` gives the finite-horizon
answer, the best return within N steps (T^N applied to 0, exact). ``python -m dqn_patrol.optimum OVERRIDES``
prints the optimal patrol and the threshold mu*(gamma) of every segment, and draws the optimal route.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.env.maps import winding as route_winding
from dqn_patrol.env.reward import reward_table
from dqn_patrol.env.vector import StepTables, step_tables, transition
from dqn_patrol.patrol import PatrolResult

TOL = 1e-10  # ||V - V*||_inf at the end of value iteration (and the winding bound's share of the error)
TIE = 1e-9  # actions whose Q* is within this of the best are ties; the lowest-numbered one is the policy's
MU_TOL = 1e-6  # the bisection's width on mu


@dataclass(frozen=True)
class Model:
    """The patrol env's MDP as arrays over its S states and A actions, for one configuration and gamma.

    ``reward0 + mu * reward1`` is the reward at bonus mu: eq. (7) pays mu on a bonus cell and the shaping term is
    mu times a potential difference, so every reward is affine in mu and one model serves every mu.
    """

    segment: np.ndarray  # (S,) the state's segment
    cell: np.ndarray  # (S,) its cell, r * W + c
    winding: np.ndarray  # (S,) its winding number (0 before the last segment, where the rules ignore it)
    index: np.ndarray  # (n_seg, 2B + 1, H * W) the state of (segment, winding + B, cell), -1 where none
    # Per (action, state), action first: a backup's max over the actions then runs over contiguous rows.
    next: np.ndarray  # (A, S) the next state (the state itself after a terminal move)
    terminal: np.ndarray  # (A, S) the move ends the episode: a collision or the target reached
    reached: np.ndarray  # (A, S) the move reaches the segment's target
    reward0: np.ndarray  # (A, S) the reward at mu = 0
    reward1: np.ndarray  # (A, S) the reward's slope in mu
    start: np.ndarray  # (n_seg,) each segment's start state (the last one's at the route's winding there)
    bound: int  # B: windings are clipped to -B..B (see winding_bound)
    gamma: float
    tables: StepTables

    @property
    def num_segments(self) -> int:
        return len(self.start)

    def state(self, segment: int, cell: tuple[int, int], winding: int = 0) -> int:
        """The index of a state as the env tracks it (a winding beyond +-B is read as +-B)."""
        w = min(max(winding, -self.bound), self.bound) if segment == self.tables.last else 0
        return int(self.index[segment, w + self.bound, cell[0] * self.tables.width + cell[1]])


@dataclass(frozen=True)
class Solution:
    """V*, Q* and the optimal policy of a :class:`Model` at one bonus mu (per segment, or one for all)."""

    mu: np.ndarray  # (n_seg,) the bonus of each segment's episodes
    q: np.ndarray  # (A, S) Q*: q[a, s] (``q.T`` per state)
    v: np.ndarray  # (S,) V* = max_a Q*
    policy: np.ndarray  # (S,) the optimal action: the lowest-numbered within TIE of the best
    sweeps: int  # Bellman backups done
    horizon: int | None  # None: the discounted infinite-horizon optimum; N: the best return within N steps
    plans: np.ndarray | None = None  # (N, S) with a horizon: plans[n - 1] the optimal action with n steps left

    def value_grid(self, model: Model, segment: int, winding: int = 0) -> np.ndarray:
        """(H, W) V* of a segment's states (at one winding for the last segment), NaN on obstacles."""
        return self._grid(model, self.v, segment, winding)

    def policy_grid(self, model: Model, segment: int, winding: int = 0) -> np.ndarray:
        """(H, W) the optimal action of a segment's states, -1 on obstacles."""
        return self._grid(model, self.policy, segment, winding).astype(np.intp)

    def _grid(self, model: Model, per_state: np.ndarray, segment: int, winding: int) -> np.ndarray:
        w = min(max(winding, -model.bound), model.bound) if segment == model.tables.last else 0
        idx = model.index[segment, w + model.bound]
        out = np.where(idx >= 0, per_state[np.maximum(idx, 0)], np.nan if per_state.dtype.kind == "f" else -1)
        return out.reshape(model.tables.grids.shape[1:])


# --------------------------------------------------------------------------------------------- the model


def lap_length(t: StepTables, hole: tuple[int, int]) -> float:
    """The fewest moves from a cell just right of the winding ray to one just left of it without crossing it, plus
    the crossing (inf if none): a lower bound on the moves between two crossings that both raise |winding|.

    On the last segment's grid, a breadth-first search over the env's own move table.
    """
    s, hw, w = t.last, t.hw, t.width
    grid = t.grids[s]
    rows = np.arange(hole[0])
    right = [r * w + hole[1] + 1 for r in rows if hole[1] + 1 < w and not grid[r, hole[1] + 1]]
    left = {r * w + hole[1] for r in rows if not grid[r, hole[1]]}
    dist = np.full(hw, -1)
    frontier = np.array(right, dtype=np.intp)
    dist[frontier] = 0
    d = 0
    while frontier.size:
        if left.intersection(frontier.tolist()):
            return float(d + 1)
        d += 1
        keys = s * hw + frontier
        nxt = t.next[keys].ravel()
        nxt = nxt[(nxt >= 0) & (t.cross[keys].ravel() == 0)]
        nxt = np.unique(nxt[dist[nxt] < 0])
        dist[nxt] = d
        frontier = nxt
    return math.inf


def winding_bound(gamma: float, lap: float, w0: int, horizon: int | None, r_max: float, tol: float) -> int:
    """B, the winding bound: windings in -B..B are states; a move beyond is clipped to +-B.

    A walk from winding w0 keeps |winding| <= B for at least (B - |w0|) laps (:func:`lap_length`), so the clipped
    and the env's walks earn the same rewards for that long: within a horizon of N steps B = |w0| + N / lap + 1
    is exact, and without one the values of the states with |winding| <= |w0| differ from the env's by at most
    gamma^((B - |w0|) lap) 2 r_max / (1 - gamma), which B keeps below ``tol``.
    """
    if math.isinf(lap):  # the ring is cut: the winding moves at most one away from w0
        return abs(w0) + 1
    if horizon is not None:
        return abs(w0) + int(horizon // lap) + 1
    if gamma == 0.0:
        return abs(w0) + 1
    laps = math.log(tol * (1.0 - gamma) / (2.0 * max(r_max, 1.0))) / (lap * math.log(gamma))
    return abs(w0) + max(1, math.ceil(laps))


def build_model(env: PatrolRingEnv, horizon: int | None = None, tol: float = TOL) -> Model:
    """The MDP of ``env``'s configuration (its map, segments, action set, shaping and gamma), from its own rules.

    ``horizon`` is the finite horizon the model will be solved for, if any (it sets the winding bound).
    """
    _check_gamma(env.gamma, horizon)
    t = step_tables(env)
    gamma, n_seg, hw, last = env.gamma, env.num_segments, t.hw, t.last
    route = env.route
    # The winding a patrol along the route has on entering the last segment (a patrol may arrive with another).
    w0 = route_winding(route.cells[: route.targets[-2] + 1], route.hole) if n_seg > 1 else 0
    lap = lap_length(t, route.hole)
    r_max = 1.0 + (1.0 + gamma if t.potential is not None else 1.0)  # |eq. (7)| <= 1, |shaping| <= (1 + gamma) mu
    bound = winding_bound(gamma, lap, w0, horizon, r_max, tol)
    layers = 2 * bound + 1
    free = t.grids.reshape(n_seg, hw) == 0
    index = np.full((n_seg, layers, hw), -1, dtype=np.intp)
    seg_l, cell_l, wind_l = [], [], []
    count = 0
    for s in range(n_seg):
        cells = np.flatnonzero(free[s])
        windings = range(-bound, bound + 1) if s == last else (0,)
        for w in windings:
            ids = np.arange(count, count + cells.size)
            count += cells.size
            if s == last:
                index[s, w + bound, cells] = ids
            else:  # one state for every winding: the rules read the winding on the last segment only
                index[s, :, cells] = ids[:, None]
            seg_l.append(np.full(cells.size, s))
            cell_l.append(cells)
            wind_l.append(np.full(cells.size, w))
    segment, cell, winding = (np.concatenate(x).astype(np.intp) for x in (seg_l, cell_l, wind_l))
    n_act = t.next.shape[1]
    shape = (n_act, count)
    nxt, terminal, reached = np.zeros(shape, np.intp), np.zeros(shape, bool), np.zeros(shape, bool)
    rewards = [np.zeros(shape), np.zeros(shape)]
    for a in range(n_act):
        actions = np.full(count, a)
        for mu, out in ((0.0, rewards[0]), (1.0, rewards[1])):
            lut = reward_table(mu if t.shaping == "none" else 0.0)
            # steps = 0: never at the cap, whose truncation the infinite-horizon problem does not have
            move = transition(t, lut, mu, segment, cell, winding, 0, actions)
            out[a] = move.reward
        clipped = np.clip(move.winding, -bound, bound)
        after = index[segment, clipped + bound, move.pos]
        terminal[a] = move.terminated
        reached[a] = move.advance | move.loop_completed  # a reached target, on the last segment or before
        nxt[a] = np.where(move.terminated, np.arange(count), after)
    start_w = np.where(np.arange(n_seg) == last, w0, 0)
    start = index[np.arange(n_seg), start_w + bound, t.start]
    return Model(
        segment, cell, winding, index, nxt, terminal, reached, rewards[0], rewards[1] - rewards[0], start, bound,
        gamma, t,
    )  # fmt: skip


def _check_gamma(gamma: float, horizon: int | None) -> None:
    if horizon is None and not gamma < 1.0:
        raise ValueError(f"agent.gamma={gamma}: the discounted optimum needs gamma < 1 (or a finite horizon)")


# ------------------------------------------------------------------------------------------------ solving


def solve(
    model: Model,
    mu: float | np.ndarray,
    horizon: int | None = None,
    tol: float = TOL,
    v0: np.ndarray | None = None,
) -> Solution:
    """Value iteration: V <- max_a [r(s, a) + gamma (1 - terminal) V(s')], the Bellman optimality equation that
    eq. (4)'s target samples.

    Args:
        model: the MDP (:func:`build_model`).
        mu: the bonus of eq. (7), one for every segment or an (n_seg,) array, one per segment.
        horizon: None, the discounted optimum (gamma < 1), iterated until ||V - V*|| <= tol; or N, exactly N
            backups from V = 0, the best return within N steps.
        v0: a start for the infinite-horizon iteration (any V converges; a near one sooner).
    """
    gamma = model.gamma
    _check_gamma(gamma, horizon)
    mus = np.broadcast_to(np.asarray(mu, dtype=np.float64), (model.num_segments,)).copy()
    reward = model.reward0 + mus[model.segment] * model.reward1
    cont = np.where(model.terminal, 0.0, gamma)
    v = np.zeros(len(model.segment)) if v0 is None or horizon is not None else v0.copy()
    # ||V_k+1 - V_k|| <= tol (1 - gamma) / gamma gives ||V_k+1 - V*|| <= tol (a gamma-contraction)
    stop = tol * (1.0 - gamma) / gamma if gamma > 0 else math.inf
    sweeps = 0
    q = reward.copy()
    plans = None if horizon is None else np.zeros((horizon, len(v)), dtype=np.int8)
    while horizon is None or sweeps < horizon:
        q = v[model.next]
        q *= cont
        q += reward
        v_new = q.max(axis=0)
        if plans is not None:
            plans[sweeps] = _greedy(q, v_new)
        sweeps += 1
        change = float(np.abs(v_new - v).max())
        v = v_new
        if horizon is None and change <= stop:
            break
    return Solution(mus, q, v, _greedy(q, v), sweeps, horizon, plans)


def _greedy(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.argmax(q >= v - TIE, axis=0)


def reaches(model: Model, sol: Solution, states: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: whether the optimal policy, from each state (default: each segment's start), reaches its target.

    The stationary policy of the infinite-horizon optimum: the model is deterministic, so a walk that comes back to
    a state it has visited cycles for ever. With a horizon N: the optimal plan (its action depends on the steps
    left), within N steps.
    """
    cur = model.start.copy() if states is None else np.asarray(states, dtype=np.intp).copy()
    done = np.zeros(cur.size, dtype=bool)
    hit = np.zeros(cur.size, dtype=bool)
    seen = np.zeros((cur.size, len(model.segment)), dtype=bool)
    rows = np.arange(cur.size)
    t = 0
    while not done.all():
        if sol.plans is not None and t == len(sol.plans):
            break
        live = rows[~done]
        s = cur[live]
        cycle = seen[live, s] if sol.plans is None else np.zeros(live.size, dtype=bool)
        seen[live, s] = True
        a = sol.policy[s] if sol.plans is None else sol.plans[len(sol.plans) - 1 - t, s]
        hit[live] = model.reached[a, s] & ~cycle
        done[live] = model.terminal[a, s] | cycle
        cur[live] = model.next[a, s]
        t += 1
    return hit


def threshold(model: Model, tol: float = MU_TOL) -> np.ndarray:
    """(n_seg,) mu*(gamma) of each segment: the bonus from which the optimal policy, started on the segment's
    start, no longer reaches its target (bisection on mu in [0, 1], all segments at once).

    ``inf`` where the optimum still reaches the target at mu = 1, 0 where it does not at mu = 0. Bisection takes
    the optimum to reach the target below mu* and not above (every ring map tried; a test checks both sides).
    """
    n = model.num_segments
    lo, hi = np.zeros(n), np.ones(n)
    at_one = solve(model, hi)
    out = np.where(reaches(model, at_one), math.inf, np.nan)
    at_zero = solve(model, lo)
    out = np.where(np.isnan(out) & ~reaches(model, at_zero), 0.0, out)
    v = at_zero.v
    while (hi - lo).max() > tol:
        mid = (lo + hi) / 2
        sol = solve(model, mid, v0=v)
        v = sol.v
        ok = reaches(model, sol)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(np.isnan(out), (lo + hi) / 2, out)


# ------------------------------------------------------------------------------------------ the patrol


@dataclass(frozen=True)
class Segment:
    """One segment of the optimal patrol, as the env played it."""

    start: tuple[int, int]
    target: tuple[int, int]
    reached: bool
    steps: int  # to the target, or to the first repeated state (a cycle) or a collision
    ret: float  # the discounted return of the segment's episode (up to the cycle's start: the rest is in V*)
    value: float  # V* of the start state


@dataclass(frozen=True)
class Patrol:
    """The optimal policy driven round the loop in the env itself, segment after segment."""

    segments: list[Segment]
    result: PatrolResult  # for dqn_patrol.render.draw_route
    states: np.ndarray  # (N,) the model's state before each move, in order (each once: a repeat ends the patrol)
    observations: np.ndarray  # (N, obs_dim) what the env showed the agent in each of those states

    @property
    def completed(self) -> bool:
        return self.result.completed


def optimal_patrol(env: PatrolRingEnv, model: Model, sol: Solution) -> Patrol:
    """Drive the optimal (stationary) policy from S in a copy of ``env`` without its step cap, until it completes
    the loop, collides, or comes back to a state (a cycle: it will never reach that segment's target)."""
    import copy

    sim = copy.deepcopy(env)
    sim.max_episode_steps = sys.maxsize  # the infinite-horizon policy; the cap is not part of its problem
    obs, _ = sim.reset(options={"restart": True})
    gamma, segments, states, observations = model.gamma, [], [], []
    path, total_steps, ret_all, reason = [sim.agent_pos], 0, 0.0, "cycle"
    while True:
        seg, start = sim.segment, sim.agent_pos
        first = model.state(seg, start, sim.state_dict()["winding"])
        seen, steps, ret = {first}, 0, 0.0
        info: dict[str, object] = {}
        while True:
            s = model.state(seg, sim.agent_pos, sim.state_dict()["winding"])
            states.append(s)
            observations.append(obs)
            obs, reward, terminated, _, info = sim.step(int(sol.policy[s]))
            ret += gamma**steps * reward
            steps += 1
            ret_all += reward
            path.append(sim.agent_pos)
            if terminated:
                break
            nxt = model.state(seg, sim.agent_pos, sim.state_dict()["winding"])
            if nxt in seen:
                break
            seen.add(nxt)
        total_steps += steps
        reached = bool(info.get("target_reached"))
        segments.append(Segment(start, sim.target, reached, steps, ret, float(sol.v[first])))
        if info.get("collision"):
            reason = "collision"
        if not reached or info.get("loop_completed"):
            break
        obs, _ = sim.reset()
    done = bool(info.get("loop_completed"))
    blocked = [(int(r), int(c)) for r, c in np.argwhere(sim.blocked)]
    reached_n = sum(s.reached for s in segments)
    result = PatrolResult(
        done, int(reason == "collision"), total_steps, reached_n, path, blocked, "loop completed" if done else reason,
        ret=ret_all,
    )  # fmt: skip
    return Patrol(segments, result, np.array(states, dtype=np.intp), np.stack(observations))


def describe(env: PatrolRingEnv, mu: float) -> tuple[Patrol, float]:
    """The optimal patrol of ``env`` at bonus ``mu`` and the seconds the model and the solve took."""
    t0 = time.perf_counter()
    model = build_model(env)
    sol = solve(model, mu)
    seconds = time.perf_counter() - t0
    return optimal_patrol(env, model, sol), seconds


def summary(patrol: Patrol, n_segments: int) -> str:
    """What the optimal patrol does, in a few words."""
    if patrol.completed:
        steps = [s.steps for s in patrol.segments]
        return f"completes the loop in {sum(steps)} steps ({min(steps)} to {max(steps)} a segment)"
    stop = len(patrol.segments) - 1
    what = "collides" if patrol.result.reason == "collision" else "loiters on a cycle of cells"
    return f"{what} in segment {stop} (of 0..{n_segments - 1}) instead of reaching its target"


# --------------------------------------------------------------------------------------------- the command


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dqn_patrol.optimum", description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*", help="the training config's overrides (mu=0.06 agent.gamma=0.9 ...)")
    parser.add_argument("--png", type=Path, default=None, help="draw the optimal route to this PNG")
    args = parser.parse_args(argv)
    from dqn_patrol.env.errors import SettingError

    try:
        lines = report(args.overrides, args.png)
    except (SettingError, ValueError, OSError) as err:  # a bad override or map, gamma = 1, an unwritable PNG
        message = f"{err.filename}: {err.strerror}" if isinstance(err, OSError) and err.filename else str(err)
        print(f"error: {' '.join(message.split())}", file=sys.stderr)
        sys.exit(2)
    print("\n".join(lines))


def report(overrides: list[str], png: Path | None = None) -> list[str]:
    """The lines ``python -m dqn_patrol.optimum OVERRIDES`` prints (and the route drawn to ``png``)."""
    from dqn_patrol.config import ConfigError, compose_config, describe_config_error, is_patrol, validate
    from dqn_patrol.run.loop import make_patrol_env

    try:
        cfg = compose_config(overrides)
    except ConfigError:
        raise
    except Exception as err:  # Hydra and OmegaConf raise many types for a bad override
        raise ConfigError(describe_config_error(err)) from None
    validate(cfg)
    if not is_patrol(cfg):
        raise ConfigError(f"env.id={cfg.env.id}: the solver is the patrol env's (its MDP is finite and known)")
    env = make_patrol_env(cfg)
    mu, gamma = cfg.variant.mu, cfg.agent.gamma
    t0 = time.perf_counter()
    model = build_model(env)
    sol = solve(model, mu)
    solve_ms = 1000 * (time.perf_counter() - t0)
    patrol = optimal_patrol(env, model, sol)
    t1 = time.perf_counter()
    mu_star = threshold(model)
    bisect_s = time.perf_counter() - t1
    cap = env.max_episode_steps
    capped_model = build_model(env, horizon=cap)
    capped = solve(capped_model, mu, horizon=cap)
    cap_reach = reaches(capped_model, capped)
    switch = "" if cfg.variant.mu_switch_step is None else " (the variant's mu until its switch to 0)"
    lines = [
        f"optimum of {cfg.env.map}, {env.num_segments} segments, {env.n_actions} actions, shaping "
        f"{env.shaping}: mu = {mu:g}{switch}, gamma = {gamma:g}",
        f"exact value iteration: {len(model.segment):,} states, {sol.sweeps} sweeps, {solve_ms:.0f} ms "
        f"(model and solve); winding bound {model.bound}",
        f"the optimal patrol {summary(patrol, env.num_segments)}",
        f"{'segment':>7} {'start':>8} {'target':>8} {'steps':>5} {'reaches':>7} {'V*(start)':>9} "
        f"{'mu*(gamma)':>10} {f'V{cap}(start)':>11} {f'reaches<={cap}':>11}",
    ]
    for s in range(env.num_segments):
        seg = patrol.segments[s] if s < len(patrol.segments) else None
        steps = f"{seg.steps}" if seg else "-"
        got = ("yes" if seg.reached else "no") if seg else "-"
        start = divmod(int(model.tables.start[s]), model.tables.width)
        target = divmod(int(model.tables.target[s]), model.tables.width)
        lines.append(
            f"{s:>7} {_cell(start):>8} {_cell(target):>8} {steps:>5} {got:>7} {sol.v[model.start[s]]:>9.4f} "
            f"{_mu(mu_star[s]):>10} {capped.v[capped_model.start[s]]:>11.4f} "
            f"{'yes' if cap_reach[s] else 'no':>11}"
        )
    finite = mu_star[np.isfinite(mu_star)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        span = f"{lo:.4f}" if hi - lo < 2 * MU_TOL else f"{lo:.4f} to {hi:.4f}"
        lines += [
            f"mu*(gamma) = {span} (1 - gamma = {1 - gamma:.4f}): above it the optimal policy loiters",
            f"  instead of reaching the target (bisection to {MU_TOL:g} on every segment, {bisect_s:.2f} s)",
        ]
    lines += [
        "V*: the discounted return of a segment's episode without the step cap (the ground truth);",
        f"V{cap}: the best within env.max_episode_steps={cap} steps (finite horizon, a plan that sees the time)",
    ]
    if png is not None:
        from dqn_patrol.render import draw_route

        draw_route(env, patrol.result, png, title=f"optimum at mu={mu:g}, gamma={gamma:g}:")
        lines.append(f"optimal route drawn to {png}")
    return lines


def _cell(c: tuple[int, int]) -> str:
    return f"({c[0]},{c[1]})"


def _mu(x: float) -> str:
    return "> 1" if math.isinf(x) else f"{x:.4f}"


if __name__ == "__main__":
    main()
