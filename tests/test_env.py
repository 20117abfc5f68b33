from __future__ import annotations

from itertools import pairwise

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dqn_patrol
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.maps import MOVES_4, legal_move
from tests.conftest import SMALL_RING

UP, DOWN, LEFT, RIGHT = range(4)


def drive_route(env: PatrolRingEnv, upto_segment: int | None = None):
    """Drive the robot along the env's own route; returns the infos of every step."""
    infos = []
    cells = env.route.cells
    for a, b in pairwise(cells):
        action = MOVES_4.index((b[0] - a[0], b[1] - a[1]))
        _, _, terminated, _, info = env.step(action)
        infos.append(info)
        if info["loop_completed"]:
            break
        if terminated:
            if upto_segment is not None and env.segment + 1 >= upto_segment:
                break
            env.reset()
    return infos


@pytest.mark.parametrize("kwargs", [{}, {"observation": "coords"}, {"actions": 8}, {"map": "corridor30"}])
def test_check_env(kwargs):
    check_env(gym.make(dqn_patrol.ENV_ID, **kwargs).unwrapped, skip_render_check=True)


def test_gym_make_takes_options_as_keywords():
    env = gym.make(dqn_patrol.ENV_ID, map="corridor30", mu=0.5, segments=4, observation="coords")
    base = env.unwrapped
    assert base.pmap.name == "corridor30" and base.mu == 0.5 and base.num_segments == 4
    assert env.observation_space.shape == (2,)


def test_observation_layout():
    env = PatrolRingEnv(view_size=5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3 * 25 + 4,) and obs.dtype == np.float32
    walls, blocked, target = obs[:25].reshape(5, 5), obs[25:50].reshape(5, 5), obs[50:75].reshape(5, 5)
    r, c = env.agent_pos  # (2, 14): the boundary two rows up, the core two rows down
    assert walls[0].all() and walls[4].all() and not walls[1:4].any()
    assert not blocked.any() and not target.any()
    tr, tc = env.target
    np.testing.assert_allclose(obs[75:77], [(tr - r) / 29, (tc - c) / 29], rtol=1e-6)
    np.testing.assert_allclose(obs[77:], np.clip([(tr - r) / 3, (tc - c) / 3], -1, 1), rtol=1e-6)


def test_segments_advance_block_behind_and_complete_the_loop():
    env = PatrolRingEnv(segments=4)
    env.reset(seed=0)
    infos = drive_route(env)
    reached = [i for i in infos if i["target_reached"]]
    assert len(reached) == 4 and infos[-1]["loop_completed"]
    assert env.blocked.sum() == 3  # one cell behind each intermediate target; none behind S
    cells, targets = env.route.cells, env.route.targets
    for t in targets[:-1]:
        assert env.blocked[cells[t - 1]] and env.grid[cells[t - 1]] == 1
    # After the last target, the next reset restarts the patrol with a clean grid.
    env.reset()
    assert env.segment == 0 and not env.blocked.any() and env.agent_pos == env.pmap.start


def test_reached_target_is_the_next_start_and_blocked_cell_is_an_obstacle():
    env = PatrolRingEnv(segments=4)
    env.reset(seed=0)
    drive_route(env, upto_segment=1)
    first = env.route.cells[env.route.targets[0]]
    behind = env.route.cells[env.route.targets[0] - 1]
    _, info = env.reset()
    assert info["segment"] == 1 and env.agent_pos == first
    move = (behind[0] - first[0], behind[1] - first[1])
    _, reward, terminated, _, info = env.step(MOVES_4.index(move))
    assert reward == -1.0 and terminated and info["collision"]  # cannot go "backward"
    env.reset()
    assert env.agent_pos == first  # a collision restarts the current segment


def test_segments_1_needs_a_real_loop_not_a_step_off_and_back():
    env = PatrolRingEnv(segments=1, mu=0.0)
    env.reset(seed=0)
    assert env.target == env.pmap.start
    _, r1, t1, _, _ = env.step(RIGHT)
    _, r2, t2, _, info = env.step(LEFT)  # back on S without going round: not the target
    assert (r1, r2, t1, t2) == (0.0, 0.0, False, False) and not info["target_reached"]
    env.reset(options={"restart": True})
    infos = drive_route(env)
    assert infos[-1]["loop_completed"] and sum(i["target_reached"] for i in infos) == 1


def test_collision_and_mu_rewards():
    env = PatrolRingEnv(mu=0.25, segments=8)
    env.reset(seed=0)  # (2, 14): the middle row of the 3-wide corridor earns mu
    _, reward, terminated, truncated, _ = env.step(RIGHT)
    assert reward == 0.25 and not terminated and not truncated
    env.step(UP)  # (1, 15): next to the wall, 0
    _, reward, terminated, _, info = env.step(UP)  # into the boundary
    assert reward == -1.0 and terminated and info["collision"]
    with pytest.raises(RuntimeError):
        env.step(UP)


def test_truncation_is_not_termination_and_restarts_the_segment():
    env = PatrolRingEnv(max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(2):
        _, _, terminated, truncated, _ = env.step(RIGHT)
        assert not terminated and not truncated
    _, _, terminated, truncated, _ = env.step(RIGHT)
    assert truncated and not terminated
    env.reset()
    assert env.agent_pos == env.pmap.start


def test_reset_start_option_and_bad_start():
    env = PatrolRingEnv()
    env.reset(seed=0, options={"start": (27, 5)})
    assert env.agent_pos == (27, 5)
    with pytest.raises(ValueError, match="not a free cell"):
        env.reset(options={"start": (0, 0)})


def test_same_seed_rollouts_are_equal():
    def rollout(seed):
        env = gym.make(dqn_patrol.ENV_ID, mu=0.5)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(300):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
            if term or trunc:
                obs, _ = env.reset()
        return np.concatenate(out)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_eight_actions_no_corner_cutting():
    grid = np.zeros((3, 3), dtype=np.uint8)
    grid[0, 1] = 1
    assert legal_move(grid, (1, 0), (-1, 1)) is None  # would cut the corner of (0, 1)
    assert legal_move(grid, (1, 0), (1, 1)) == (2, 1)


def test_state_dict_round_trip_mid_segment():
    env = PatrolRingEnv(segments=4)
    env.reset(seed=0)
    drive_route(env, upto_segment=1)
    env.reset()
    env.step(RIGHT)
    state = env.state_dict()
    other = PatrolRingEnv(segments=4)
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.observe(), env.observe())
    assert other.segment == env.segment and np.array_equal(other.grid, env.grid)


def test_small_ascii_map_env(write_map):
    env = PatrolRingEnv(map=str(write_map(SMALL_RING)), segments=3)
    env.reset(seed=0)
    assert drive_route(env)[-1]["loop_completed"]


def test_memoised_observations_are_computed_ones():
    """Twice round the route (every segment advance, a restart), random moves, then a loaded state with a grid
    of its own: every observation is what the env computes from scratch, and callers get their own copy."""
    env = PatrolRingEnv()

    def check(obs: np.ndarray) -> None:
        np.testing.assert_array_equal(obs, env._compute_observation())
        obs[:] = 7.0  # the caller's copy, not the memo's
        np.testing.assert_array_equal(env.observe(), env._compute_observation())

    def step(action: int) -> None:
        obs, _, term, trunc, _ = env.step(action)
        check(obs)
        if term or trunc:
            check(env.reset()[0])

    check(env.reset()[0])
    cells = env.route.cells
    for _ in range(2):
        for a, b in pairwise(cells):
            step(env.moves.index((b[0] - a[0], b[1] - a[1])))
    assert env.segment == 0 and env.blocked.sum() == 0  # restarted after the second loop
    for action in np.random.default_rng(0).integers(4, size=2000):
        step(int(action))
    state = env.state_dict()
    state["grid"][env.pmap.start[0] + 1, env.pmap.start[1]] = 1  # a grid its segment does not imply
    env.load_state_dict(state)
    check(env.observe())
    for action in np.random.default_rng(1).integers(4, size=2000):
        step(int(action))
