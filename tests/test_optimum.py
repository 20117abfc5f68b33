"""The exact solver: hand-worked values on a tiny ring, brute force over action sequences, the env's own play, and
the ring30 claims (the optimum stops reaching targets at mu = 1 - gamma; below it, the middle lane)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dqn_patrol import optimum
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.env.maps import parse_ascii
from dqn_patrol.env.reward import bonus_mask

# A 9x9 ring round a one-cell core (4, 4): the cells two steps from the core pay the bonus (their 3x3 block is
# free), those next to the core or the wall do not. With 2 segments the first target is (5, 4), below the core,
# reached from S in 5 moves at best: S (2,4), (3,4), (3,3), (4,3), (5,3), (5,4).
TINY = "#########\n#.......#\n#...S...#\n#.......#\n#...#...#\n#.......#\n#.......#\n#.......#\n#########\n"


def tiny_env(**kwargs: object) -> PatrolRingEnv:
    return PatrolRingEnv(parse_ascii(TINY, "tiny"), segments=2, **kwargs)  # type: ignore[arg-type]


def solved(env: PatrolRingEnv, mu: float, horizon: int | None = None) -> tuple[optimum.Model, optimum.Solution]:
    model = optimum.build_model(env, horizon=horizon)
    return model, optimum.solve(model, mu, horizon=horizon)


def test_the_tiny_ring_is_the_one_worked_by_hand():
    env = tiny_env()
    assert env.target == (5, 4) and env.pmap.start == (2, 4)
    bonus = bonus_mask(env.grid)
    assert bonus[2, 4] and bonus[6, 4] and bonus[6, 3] and not bonus[5, 3] and not bonus[3, 4]


@pytest.mark.parametrize("gamma", [0.8, 0.9])
def test_hand_worked_values_below_the_threshold(gamma):
    mu = 0.5 * (1 - gamma)
    model, sol = solved(tiny_env(gamma=gamma), mu)
    v = sol.value_grid(model, 0)
    # Next to the target: step onto it now (1); waiting k steps on bonus cells is worth
    # mu (1 - gamma^k) / (1 - gamma) + gamma^k < 1 whenever mu < 1 - gamma.
    assert v[6, 4] == pytest.approx(1.0, abs=1e-9)
    # Two steps away along the bonus row (6, 3) -> (6, 4) -> target: mu + gamma (through (5, 3) only gamma).
    assert v[6, 3] == pytest.approx(mu + gamma, abs=1e-9)
    assert sol.policy_grid(model, 0)[6, 3] == 3  # right, onto (6, 4)


def test_hand_worked_values_above_the_threshold_and_at_mu_0():
    gamma = 0.9
    mu = 0.15  # > 1 - gamma: loitering on the bonus cells forever, mu / (1 - gamma) = 1.5, beats any target
    model, sol = solved(tiny_env(gamma=gamma), mu)
    assert sol.value_grid(model, 0)[6, 4] == pytest.approx(mu / (1 - gamma), abs=1e-9)
    assert not optimum.reaches(model, sol)[0]
    model, sol = solved(tiny_env(gamma=gamma), 0.0)
    assert sol.v[model.start[0]] == pytest.approx(gamma**4, abs=1e-12)  # the target 5 moves away, nothing before
    assert optimum.reaches(model, sol).all()


@pytest.mark.parametrize("gamma", [0.8, 0.9])
def test_the_tiny_rings_threshold_is_1_minus_gamma(gamma):
    # S is a bonus cell on the bonus ring, whose cell (6, 4) is next to the target: the target beats loitering
    # exactly when 1 > mu / (1 - gamma).
    model = optimum.build_model(tiny_env(gamma=gamma))
    mu_star = optimum.threshold(model)
    assert mu_star[0] == pytest.approx(1 - gamma, abs=optimum.MU_TOL)


def brute_force(env: PatrolRingEnv, depth: int, gamma: float) -> float:
    """The best discounted return of every action sequence of ``depth`` moves from the env's state, by its step."""
    state = env.state_dict()
    best = -math.inf
    for a in range(env.n_actions):
        env.load_state_dict(state)
        _, reward, terminated, _, _ = env.step(a)
        value = reward if terminated or depth == 1 else reward + gamma * brute_force(env, depth - 1, gamma)
        best = max(best, value)
    env.load_state_dict(state)
    return best


def drive_to_last_segment(env: PatrolRingEnv) -> None:
    """Along the route to the first target, then the reset that starts the next (last) segment."""
    env.reset(options={"restart": True})
    cells = env.route.cells
    for a, b in itertools.pairwise(cells[: env.route.targets[0] + 1]):
        env.step(env.moves.index((b[0] - a[0], b[1] - a[1])))
    env.reset()
    assert env.segment == env.num_segments - 1


@pytest.mark.parametrize(
    ("mu", "kwargs", "depth"),
    [
        (0.0, {}, 5),
        (0.05, {}, 6),
        (0.3, {}, 5),
        (0.05, {"shaping": "progress"}, 5),
        (0.2, {"actions": 8}, 4),
    ],
)
def test_value_iteration_matches_brute_force(mu, kwargs, depth):
    gamma = 0.9
    env = tiny_env(mu=mu, gamma=gamma, **kwargs)
    model, finite = solved(env, mu, horizon=depth)
    _, discounted = solved(env, mu)
    for segment in range(env.num_segments):
        if segment == 0:
            env.reset(options={"restart": True})
        else:
            drive_to_last_segment(env)
        best = brute_force(env, depth, gamma)
        # T^depth 0 is the best return within depth moves: exactly the brute force's
        assert finite.v[model.start[segment]] == pytest.approx(best, abs=1e-12), segment
        # and V* differs from it by at most what the moves after depth can earn
        r_max = max(1.0, mu) * (2 if kwargs.get("shaping") else 1)
        assert abs(discounted.v[discounted_start(env, segment)] - best) <= gamma**depth * r_max / (1 - gamma) + 1e-9


def discounted_start(env: PatrolRingEnv, segment: int) -> int:
    return int(optimum.build_model(env).start[segment])


@pytest.mark.parametrize("mu", [0.06, 0.09])
def test_ring30_the_optimal_path_runs_along_the_middle_lane_then_steps_onto_the_target(mu):
    env = PatrolRingEnv(mu=mu, gamma=0.9)
    model, sol = solved(env, mu)
    patrol = optimum.optimal_patrol(env, model, sol)
    assert patrol.completed and all(s.reached for s in patrol.segments)
    path, at = patrol.result.path, 0
    for s, seg in enumerate(patrol.segments):
        bonus = bonus_mask(model.tables.grids[s])  # the middle lane, less the cells next to a blocked one
        leg = path[at : at + seg.steps + 1]
        assert leg[0] == seg.start and leg[-1] == seg.target
        # After the first move (from a target next to the core, whose neighbours pay nothing) the path keeps to
        # the bonus cells, then steps onto the target. At a corner target the lane bends away from it: there the
        # smaller bonus (mu = 0.06) cuts through one cell that pays nothing, the larger (0.09) detours round it.
        between = [bool(bonus[c]) for c in leg[2:-1]]
        corner_cut = 1 if mu < 0.08 else 0
        assert len(leg) > 3 and all(between[: len(between) - corner_cut]), (seg, leg)
        # The env's own play returns what V* says: the model is the env's MDP.
        assert seg.ret == pytest.approx(seg.value, abs=1e-9)
        at += seg.steps


@pytest.mark.parametrize("gamma", [0.9, 0.95])
def test_ring30_the_optimum_stops_reaching_targets_at_exactly_1_minus_gamma(gamma):
    model = optimum.build_model(PatrolRingEnv(gamma=gamma))
    mu_star = optimum.threshold(model)
    assert np.abs(mu_star - (1 - gamma)).max() <= optimum.MU_TOL  # every segment
    # bisection's premise, on both sides: every target reached just below, none just above
    assert optimum.reaches(model, optimum.solve(model, (1 - gamma) - 1e-4)).all()
    assert not optimum.reaches(model, optimum.solve(model, (1 - gamma) + 1e-4)).any()


def test_the_winding_bound_does_not_move_the_values_at_the_starts():
    env = PatrolRingEnv(mu=0.05, segments=4)
    model = optimum.build_model(env)
    wider = optimum.build_model(env, tol=1e-30)  # a larger bound
    assert wider.bound > model.bound
    a, b = optimum.solve(model, 0.05), optimum.solve(wider, 0.05)
    assert np.abs(a.v[model.start] - b.v[wider.start]).max() <= 1e-9


def test_shaping_keeps_the_optimum_of_mu_0():
    # Potential-based shaping (Ng et al. 1999): the optimal patrol at mu = 0.5 is mu = 0's, loop completed.
    env = PatrolRingEnv(mu=0.5, shaping="progress", segments=4)
    model, sol = solved(env, 0.5)
    assert optimum.optimal_patrol(env, model, sol).completed
    assert np.isinf(optimum.threshold(model)).all()  # reached at every mu in [0, 1]


def test_gamma_1_has_no_discounted_optimum():
    model = optimum.build_model(tiny_env(gamma=1.0), horizon=3)
    with pytest.raises(ValueError, match="gamma < 1"):
        optimum.solve(model, 0.1)
    assert optimum.solve(model, 0.1, horizon=3).sweeps == 3


def test_the_command_prints_the_optimum_and_draws_the_route(tmp_path, capsys):
    png = tmp_path / "route.png"
    optimum.main(["mu=0.5", "env.segments=4", "--png", str(png)])
    out = capsys.readouterr().out
    assert "the optimal patrol loiters on a cycle of cells in segment 0" in out
    assert "mu*(gamma) = 0.1000 (1 - gamma = 0.1000)" in out
    assert png.stat().st_size > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["mu=-3"], "error: mu=-3.0: must be a number in [0, 1]"),
        (["agent.gamma=1"], "error: agent.gamma=1.0: the discounted optimum needs gamma < 1"),
        (["env.nope=1"], "error: env.nope: no such config key"),
    ],
)
def test_a_bad_command_line_is_one_line_and_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        optimum.main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1, err


def test_the_solver_imports_neither_hydra_nor_omegaconf():
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, dqn_patrol.optimum\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('hydra', 'omegaconf')))"
    )
    root = Path(optimum.__file__).parent.parent
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False, cwd=root)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", proc.stdout
