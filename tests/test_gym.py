"""Any Gymnasium env: the loop on CartPole-v1 and Acrobot-v1 (batch = single, exact resume, periodic
evaluation, the best weights kept), the env's exact state without pickling, and the one-line refusals."""

from __future__ import annotations

import json
import subprocess

import gymnasium
import numpy as np
import pytest

from dqn_patrol.config import compose_config
from dqn_patrol.env.gym_rows import EvalPool, GymSeedEnv
from dqn_patrol.train import Training, train
from tests.conftest import PYTHON, ROOT
from tests.test_reliability import raw_points

# CartPole with RL Zoo's settings, cut small: a 32-wide net learning every 4 env steps, two learning steps each.
SMALL = ["zoo=cartpole", "agent.hidden=[32]", "agent.learn_start=100", "agent.learn_every=4", "agent.gradient_steps=2"]
SMALL += ["train.max_env_steps=1200", "train.eval_period=400", "train.eval_episodes=3", "train.score_episodes=5"]
SMALL += ["train.log_every=4", "train.log_stats_every=40", "train.progress=false"]
TIMES = ("operation_time_s",)


def without_times(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in TIMES}


def test_a_seed_in_a_cartpole_batch_is_its_single_run(tmp_path):
    batch = train(compose_config([*SMALL, "seed=3", "train.num_seeds=2"]), tmp_path / "b")
    (single,) = train(compose_config([*SMALL, "seed=4"]), tmp_path / "s")
    assert without_times(batch[1]) == without_times(single)
    np.testing.assert_array_equal(
        np.load(tmp_path / "b" / "seed4" / "losses.npy"), np.load(tmp_path / "s" / "losses.npy")
    )
    assert single["env_id"] == "CartPole-v1" and single["env_steps"] == 1200 and single["score_episodes"] == 5
    assert single["best_eval_env_step"] in (400, 800, 1200) and single["best_score"] is not None
    assert batch[0] != batch[1]  # two seeds, two runs
    tags = {tag for tag, _ in raw_points(tmp_path / "s")}
    assert {"eval/return", "train/loss", "train/episode_reward"} <= tags and "train/mu" not in tags


@pytest.mark.parametrize("kill_at", [2, 3])
def test_a_cartpole_run_resumes_exactly(tmp_path, kill_at):
    """Stopped right after a checkpoint mid-episode, the run resumes to the uninterrupted one: its env rebuilt from
    its episode's start and actions, the best weights and every TensorBoard point."""
    over = [*SMALL, "train.checkpoint_every=500", "train.num_seeds=2"]
    ref = train(compose_config(over), tmp_path / "ref")
    run = Training(compose_config(over), tmp_path / "run")
    real_save, calls = run.save, [0]

    def save_then_die() -> None:
        real_save()
        calls[0] += 1
        if calls[0] == kill_at:  # the fresh start's checkpoint, then env steps 500, 1000
            raise KeyboardInterrupt

    run.save = save_then_die  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        run.run()
    resumed = train(compose_config(over), tmp_path / "run")
    assert [without_times(m) for m in resumed] == [without_times(m) for m in ref]
    for d in ("seed0", "seed1"):
        ours, theirs = (np.load(tmp_path / name / d / "losses.npy") for name in ("run", "ref"))
        np.testing.assert_array_equal(ours, theirs)
        points = raw_points(tmp_path / "run" / d)
        assert sorted(points) == sorted(raw_points(tmp_path / "ref" / d)) and len(points) == len(set(points))


def has_box2d() -> bool:
    try:
        import Box2D  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.parametrize(
    "env_id",
    [
        "Acrobot-v1",
        "MountainCar-v0",
        pytest.param("LunarLander-v3", marks=pytest.mark.skipif(not has_box2d(), reason="make classic installs Box2D")),
    ],
)
def test_an_env_is_rebuilt_from_its_episode_start_and_actions(env_id):
    env = GymSeedEnv(env_id, seed=7)
    env.reset()
    rng = np.random.default_rng(0)
    n = env.n_actions
    for _ in range(3):  # a later episode starts from np_random's state, not from the seed
        while True:
            *_, terminated, truncated = env.step(int(rng.integers(n)))
            if terminated or truncated or env.steps == 40:
                break
        if env.steps < 40:
            env.reset()
    env.reset()
    for _ in range(25):
        env.step(int(rng.integers(n)))
    copy = GymSeedEnv(env_id, seed=7)
    copy.load_state_dict(env.state_dict())
    assert np.array_equal(copy.obs, env.obs) and copy.steps == env.steps == 25
    for a in (0, 2, 1, 1, 0):  # and it goes on as the original does
        assert np.array_equal(copy.step(a)[0], env.step(a)[0])
    state = env.state_dict()
    state["obs"] = state["obs"] + 1.0
    with pytest.raises(ValueError, match="did not replay"):
        GymSeedEnv(env_id, seed=7).load_state_dict(state)


def test_greedy_evaluation_episodes_are_a_function_of_the_policy_alone():
    pool = EvalPool("CartPole-v1")
    right = pool.run(lambda obs: np.ones(len(obs), dtype=np.int64), 4)
    left = pool.run(lambda obs: np.zeros(len(obs), dtype=np.int64), 4)
    assert np.array_equal(pool.run(lambda obs: np.ones(len(obs), dtype=np.int64), 4), right)
    assert (right < 20).all() and (left < 20).all()  # always pushing one way falls within a few steps
    # the same episodes played one by one with gymnasium itself
    for i, ret in enumerate(right):
        env = gymnasium.make("CartPole-v1")
        env.reset(seed=pool_seed(i))
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(1)
            total, done = total + r, terminated or truncated
        assert total == ret


def pool_seed(i: int) -> int:
    from dqn_patrol.env.gym_rows import EVAL_SEED

    return EVAL_SEED + i


def test_the_cli_trains_a_gymnasium_env_and_evaluates_it(tmp_path):
    run = tmp_path / "run"
    over = [o for o in SMALL if not o.startswith("train.max_env_steps")] + ["train.max_env_steps=800"]
    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", *over, f"hydra.run.dir={run}"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert "CartPole-v1 seed 0: final greedy score" in proc.stdout
    m = json.loads((run / "metrics.json").read_text())
    ev = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.evaluate", str(run), "--episodes", "5"], cwd=ROOT, capture_output=True, text=True
    )
    assert ev.returncode == 0, ev.stderr
    summary = json.loads(ev.stdout)
    assert summary["episodes"] == 5 and summary["mean_return"] == m["final_score"]  # the run's own score episodes
    low, high = summary["mean_return_ci95"]
    assert low <= summary["mean_return"] <= high
    gif = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.evaluate", str(run), "--episodes", "1", "--gif"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    try:
        import pygame  # noqa: F401
    except ImportError:  # classic control draws with pygame (the classic extra): without it, one line
        assert gif.returncode == 2 and "Traceback" not in gif.stderr and "--gif: CartPole-v1" in gif.stderr
        assert "make install-classic" in gif.stderr  # the .venv has no pip: Gymnasium's own hint does not work here
    else:
        from PIL import Image

        assert gif.returncode == 0, gif.stderr
        with Image.open(run / "episode.gif") as image:
            # one frame a step (Pillow merges a frame identical to the one before it into that one)
            assert 2 <= image.n_frames <= min(json.loads(gif.stdout)["max_return"] + 1, 300)


@pytest.mark.parametrize(
    ("override", "words"),
    [
        pytest.param("env.id=NoSuchEnv-v0", ["env.id=NoSuchEnv-v0", "NoSuchEnv"], marks=pytest.mark.slow),
        pytest.param(
            "env.id=no_such_module:Env-v0", ["env.id=no_such_module:Env-v0", "no_such_module"], marks=pytest.mark.slow
        ),
        ("env.id=Pendulum-v1", ["env.id=Pendulum-v1", "Discrete actions"]),
        pytest.param("env.id=Blackjack-v1", ["env.id=Blackjack-v1", "a Box of numbers"], marks=pytest.mark.slow),
        pytest.param("mu=0.5", ["mu=0.5", "patrol env's bonus"], marks=pytest.mark.slow),
        ("train.keep_best=true", ["train.keep_best=True", "needs train.eval_period"]),
    ],
)
def test_what_the_dqn_cannot_train_on_is_one_line(tmp_path, override, words):
    over = (
        ["env.id=CartPole-v1", "train.eval_period=null", override]
        if override.startswith(("mu", "train"))
        else [override]
    )
    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", *over, f"hydra.run.dir={tmp_path / 'r'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert all(w in line for w in words), line
    assert not (tmp_path / "r" / "metrics.json").exists()


def test_the_patrol_env_keeps_its_best_greedy_patrol(tmp_path):
    over = ["variant=dqn", "train.max_env_steps=1500", "train.stop_on_loop=false", "train.progress=false"]
    (m,) = train(compose_config([*over, "train.eval_period=500", "train.keep_best=true"]), tmp_path / "a")
    (plain,) = train(compose_config(over), tmp_path / "b")
    assert m["best_eval_env_step"] in (500, 1000, 1500)
    assert m["best_greedy_segments_reached"] >= 0 and isinstance(m["best_greedy_loop_completed"], bool)
    extra = {"best_eval_env_step", "best_greedy_loop_completed", "best_greedy_segments_reached"}
    assert without_times({k: v for k, v in m.items() if k not in extra}) == without_times(plain)  # it only watches
    tags = {tag for tag, _ in raw_points(tmp_path / "a")}
    assert {"eval/segments_reached", "eval/completed"} <= tags


def test_a_missing_classic_dependency_names_this_projects_install():
    """Gymnasium's hint is pip, which the .venv has not: pygame and Box2D (the classic extra) get make's target,
    any other missing package Gymnasium's own line alone."""
    from gymnasium.error import DependencyNotInstalled

    from dqn_patrol.env.gym_rows import missing

    for name in ("pygame is not installed", "Box2D is not installed"):
        said = missing(DependencyNotInstalled(f'{name}, run `pip install "gymnasium[...]"`\nmore'))
        assert said.startswith(name) and "make install-classic" in said and "more" not in said
    assert missing(DependencyNotInstalled("MuJoCo is not installed")) == "MuJoCo is not installed"
