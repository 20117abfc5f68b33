"""The mechanism study (experiments/mechanism.py, mechanism_report.py): its measures on hand-worked cases, its
tests against their definitions, the runner end to end on a tiny budget, and the committed report rebuilt from
its committed per-run files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dqn_patrol import optimum
from dqn_patrol.analysis.rows import read_rows
from dqn_patrol.analysis.stats import binomial_p, clopper_pearson
from dqn_patrol.patrol import greedy_patrol
from experiments import mechanism as M
from experiments import mechanism_report as R
from tests.test_optimum import solved, tiny_env

UP, DOWN, LEFT, RIGHT = range(4)


def test_q_errors_take_the_go_action_and_the_best_other_one_under_q_star():
    q_star = np.array([[1.0, 0.5, 0.2, 0.1], [0.0, 0.3, 0.9, 0.4]])
    q = np.array([[0.8, 0.9, 0.0, 0.0], [0.0, 0.0, 1.0, 1.4]])
    go = np.array([0, 2])
    # row 0: go 0 (0.8 - 1.0), loiter 1 (0.9 - 0.5); row 1: go 2 (1.0 - 0.9), loiter 3 (1.4 - 0.4)
    go_err, loiter_err = R.q_errors(q, q_star, go)
    assert go_err == pytest.approx((-0.2 + 0.1) / 2)
    assert loiter_err == pytest.approx((0.4 + 1.0) / 2)


@pytest.mark.parametrize("gamma", [0.8, 0.9])
def test_the_optimal_patrol_keeps_each_state_it_visits_and_its_observation(gamma):
    env = tiny_env(gamma=gamma)
    model, sol = solved(env, 0.5 * (1 - gamma))
    patrol = optimum.optimal_patrol(env, model, sol)
    states, obs = patrol.states, patrol.observations
    assert patrol.completed
    assert len(states) == len(obs) == sum(s.steps for s in patrol.segments)
    assert len(set(states.tolist())) == len(states)
    assert states[0] == model.start[0]
    # the observations are the env's in those states: the first is S's
    first, _ = env.reset(options={"restart": True})
    assert np.array_equal(obs[0], first)


def test_the_optimal_route_above_the_threshold_stops_at_its_cycle():
    env = tiny_env(gamma=0.9)
    model, sol = solved(env, 0.15)  # > 1 - gamma: the optimum loiters
    states = optimum.optimal_patrol(env, model, sol).states
    last = states[-1]
    assert int(model.next[sol.policy[last], last]) in states.tolist()  # the next move closes the cycle
    assert not model.reached[sol.policy[states], states].any()


def _policy(env, moves):
    return lambda obs: moves[env.agent_pos]


def test_a_cycle_on_bonus_cells_is_one_and_a_cycle_through_a_plain_cell_is_not():
    env = tiny_env()
    # S (2, 4) <-> (2, 5): both cells' 3x3 blocks are free
    result = greedy_patrol(env, _policy(env, {(2, 4): RIGHT, (2, 5): LEFT}))
    assert result.reason == "cycle" and R.cycle_on_bonus_cells(env, result.path)
    # S (2, 4) <-> (3, 4): (3, 4) is next to the core, no bonus
    result = greedy_patrol(env, _policy(env, {(2, 4): DOWN, (3, 4): UP}))
    assert result.reason == "cycle" and not R.cycle_on_bonus_cells(env, result.path)


@pytest.mark.parametrize(("k", "n", "p0"), [(0, 2, 0.5), (3, 10, 0.5), (7, 20, 0.8), (18, 20, 0.8)])
def test_binomial_p_is_the_exact_tail_and_matches_the_one_sided_clopper_pearson_bound(k, n, p0):
    from math import comb

    less = sum(comb(n, i) * p0**i * (1 - p0) ** (n - i) for i in range(k + 1))
    assert binomial_p(k, n, p0, "less") == pytest.approx(less)
    assert binomial_p(k, n, p0, "greater") == pytest.approx(1 - less + comb(n, k) * p0**k * (1 - p0) ** (n - k))
    low, high = clopper_pearson(k, n, level=0.90)  # its ends: the one-sided 95% bounds
    assert (binomial_p(k, n, p0, "less") < 0.05) == (high < p0)
    assert (binomial_p(k, n, p0, "greater") < 0.05) == (low > p0)
    with pytest.raises(ValueError):
        binomial_p(k, n, p0, "two-sided")


def _rows(completed: dict[tuple[str, float, float], int], n: int = 40) -> list[dict]:
    rows = []
    for g in M.GAMMAS:
        for a in M.ALGOS:
            for r in M.RATIOS:
                k = completed.get((a, r, g), 0)
                for s in range(n):
                    ok = s < k
                    rows.append({"algo": a, "gamma": g, "r": r, "seed": s, "final_completed": ok,
                                 "q_err_loiter": 0.3 if not ok else 0.0, "q_err_go": -0.1 * (s % 3),
                                 "safe_cycle": None if ok else s % 10 != 0, "final_end": "loop completed" if ok
                                 else "cycle"})  # fmt: skip
    return rows


def test_the_predictions_are_tested_as_the_design_says():
    done = {("double", r, g): 30 for r in (0.7, 0.8, 0.9) for g in M.GAMMAS}  # dqn 0/40, double 30/40
    done |= {("nstep", r, g): 30 for r in (0.7, 0.8, 0.9) for g in M.GAMMAS}  # nstep = double
    rows = _rows(done)
    p1 = R.p1(rows)
    assert [x["verdict"] for x in p1] == ["confirmed", "confirmed"]  # 0/40 under 50%
    p2 = R.pairwise(rows, "double", "dqn")
    assert all(x["verdict"] == "confirmed" for x in p2)
    p3 = R.pairwise(rows, "nstep", "double")
    assert all(x["equivalent"] and x["verdict"] == "refuted" for x in p3)  # equal rates: TOST equivalence
    p4 = R.p4(rows)
    assert all(x["verdict"] == "confirmed" for x in p4)  # loiter error 0.3 above go error <= 0 in every failure
    p5 = R.p5(rows)
    dqn = next(x for x in p5 if x["algo"] == "dqn")
    assert dqn["k"] == int(0.9 * dqn["n"])  # s % 10 != 0: 9 in 10 failures are cycles on bonus cells
    assert dqn["p"] == pytest.approx(binomial_p(dqn["k"], dqn["n"], 0.8, "greater"))


def test_p1_is_refuted_when_dqn_completes_at_r_09():
    rows = _rows({("dqn", 0.9, g): 38 for g in M.GAMMAS})
    assert [x["verdict"] for x in R.p1(rows)] == ["refuted", "refuted"]


@pytest.mark.slow
def test_the_runner_end_to_end_on_a_tiny_budget_then_reads_instead_of_training(tmp_path):
    args = ["--seeds", "2", "--pilot-seeds", "2", "--budgets", "1000,2000", "--eval-period", "1000",
            "--pilot-needed", "0", "--sweep", str(tmp_path / "sweep")]  # fmt: skip
    M.main(args)
    report = tmp_path / "sweep" / "report"
    rows = read_rows(report / "runs.csv")
    assert len(rows) == len(M.ALGOS) * len(M.RATIOS) * len(M.GAMMAS) * 2
    assert {x["budget"] for x in rows} == {1000}  # pilot-needed 0: the smallest candidate, checked by a short run
    assert (tmp_path / "sweep" / "check_gamma0.9_b1000").is_dir()
    first = (report / "mechanism.md").read_text()
    M.main(args)  # every run finished: read, not trained again; the same report, its training time not counted again
    assert (report / "mechanism.md").read_text() == first
    assert len(json.loads((report / "wall.json").read_text())["train_s"]) == 1


def test_the_committed_report_is_rebuilt_from_its_committed_per_run_files(tmp_path):
    for name in ("runs.csv", "pilot.json", "wall.json"):
        shutil.copy(M.OUT / name, tmp_path / name)
    R.render(tmp_path, M.SEEDS)
    assert (tmp_path / "mechanism.md").read_text() == (M.OUT / "mechanism.md").read_text()
