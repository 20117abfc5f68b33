"""The Python API: dqn_patrol.train / load_policy / evaluate, and the evaluate CLI's episodes and GIF."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import dqn_patrol
from dqn_patrol.config import ConfigError
from tests.conftest import PYTHON, ROOT, SMALL_RING

QUICK = ["env.segments=4", "train.max_env_steps=1500", "train.stop_on_loop=false"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("api")
    path = tmp / "small.txt"
    path.write_text("\n".join(SMALL_RING) + "\n")
    overrides = [f"env.map={path}", *QUICK]
    return overrides, dqn_patrol.train(overrides, run_dir=tmp / "run")


def test_train_returns_the_run_dir_and_the_cli_s_metrics(small_run, tmp_path):
    overrides, result = small_run
    assert result.run_dir.is_dir() and [r.run_dir for r in result.runs] == [result.run_dir]
    assert result.metrics == json.loads((result.run_dir / "metrics.json").read_text())
    assert result.metrics["env_steps"] == 1500 and result.metrics["segments"] == 4
    log = (result.run_dir / "train.log").read_text()  # the lines the CLI prints, kept with times
    assert f"run dir {result.run_dir}" in log and "greedy patrol" in log
    cli = tmp_path / "cli"
    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.train", *overrides, "train.progress=false", f"hydra.run.dir={cli}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    times = ("operation_time_s", "first_greedy_loop_time_s")
    on_cli = {k: v for k, v in json.loads((cli / "metrics.json").read_text()).items() if k not in times}
    assert on_cli == {k: v for k, v in result.metrics.items() if k not in times}
    np.testing.assert_array_equal(np.load(cli / "losses.npy"), np.load(result.run_dir / "losses.npy"))


def test_train_without_a_run_dir_uses_the_cli_s_and_continues_it(small_run, tmp_path, monkeypatch):
    overrides, _ = small_run
    monkeypatch.chdir(tmp_path)
    first = dqn_patrol.train(overrides)
    assert first.run_dir == dqn_patrol.config.default_run_dir(overrides)
    again = dqn_patrol.train(overrides)  # finished: reported, not retrained
    assert again.metrics == first.metrics
    batch = dqn_patrol.train([*overrides, "train.num_seeds=2", "seed=5"], run_dir=tmp_path / "batch")
    assert [r.metrics["seed"] for r in batch.runs] == [5, 6]
    assert [r.run_dir.name for r in batch.runs] == ["seed5", "seed6"]
    with pytest.raises(ValueError, match="holds 2 seeds"):
        _ = batch.metrics


def test_the_api_survives_importing_the_cli_modules_by_name(small_run):
    import dqn_patrol.evaluate
    import dqn_patrol.train  # binds dqn_patrol.train to the module: it stays callable

    _, result = small_run
    assert callable(dqn_patrol.train) and callable(dqn_patrol.evaluate)
    assert dqn_patrol.train(small_run[0], run_dir=result.run_dir).metrics == result.metrics
    assert dqn_patrol.evaluate(result.run_dir)["episodes"] == 1


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [(["agent.lr=-1"], "agent.lr=-1"), (["agent.nope=1"], "agent.nope"), (["variant=nope"], "variant=nope")],
)
def test_a_bad_override_raises_the_cli_s_one_line_error(overrides, needle, tmp_path):
    with pytest.raises(ConfigError, match=needle) as err:
        dqn_patrol.train(overrides, run_dir=tmp_path / "bad")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "bad").exists()


def test_load_policy_acts_greedily(small_run):
    _, result = small_run
    policy = dqn_patrol.load_policy(result.run_dir)
    obs, _ = policy.env.reset(options={"restart": True})
    q = policy.q_values(obs)
    assert policy.act(obs) == int(np.argmax(q)) and 0 <= policy.act(obs) < policy.env.n_actions
    assert policy.config.env.segments == 4


def test_evaluate_reports_completion_and_return_over_episodes(small_run):
    _, result = small_run
    greedy = dqn_patrol.evaluate(result.run_dir, episodes=5)
    assert greedy["greedy_loop_completed"] == result.metrics["greedy_loop_completed"]
    assert greedy["completion_rate"] == float(greedy["greedy_loop_completed"])  # 5 identical greedy patrols
    assert greedy["path_length"] == result.metrics["greedy_path_length"]
    low, high = greedy["completion_rate_ci95"]
    assert 0 <= low <= greedy["completion_rate"] <= high <= 1 and high - low > 0.3  # 5 episodes: wide
    noisy = dqn_patrol.evaluate(result.run_dir, episodes=20, epsilon=0.5, seed=1)
    assert noisy == dqn_patrol.evaluate(result.run_dir, episodes=20, epsilon=0.5, seed=1)
    other = dqn_patrol.evaluate(result.run_dir, episodes=20, epsilon=0.5, seed=2)
    # Another seed, other random actions: their returns can all be -1 where the policy collides at once (it does
    # on some CPUs, whose float rounding trains another policy), but the paths still differ in length.
    assert (noisy["mean_return"], noisy["mean_path_length"]) != (other["mean_return"], other["mean_path_length"])
    for bad in ({"episodes": 0}, {"epsilon": 1.5}):
        with pytest.raises(ConfigError):
            dqn_patrol.evaluate(result.run_dir, **bad)


@pytest.mark.slow  # make test: the pretrained agent's --gif (test_pretrained)
def test_evaluate_cli_episodes_and_gif(small_run):
    _, result = small_run
    cmd = [PYTHON, "-m", "dqn_patrol.evaluate", str(result.run_dir), "--episodes", "3", "--epsilon", "0.1", "--gif"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["episodes"] == 3 and (result.run_dir / "patrol.gif").stat().st_size > 1000
    from PIL import Image

    with Image.open(result.run_dir / "patrol.gif") as gif:
        assert gif.n_frames == min(summary["path_length"] + 1, 300)
    bad = subprocess.run([*cmd[:4], "--episodes", "0"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "episodes=0" in bad.stderr


def test_a_finished_run_asked_for_a_larger_budget_is_refused_with_the_reason(small_run):
    overrides, result = small_run
    with pytest.raises(ConfigError, match="holds a finished run, which cannot go on with another budget"):
        dqn_patrol.train([*overrides[:-2], "train.max_env_steps=3000", overrides[-1]], run_dir=result.run_dir)


def test_python_api_in_a_fresh_interpreter(tmp_path):
    """The documented example, as a user runs it (docs/usage.md's calls)."""
    code = (
        "import dqn_patrol\n"
        "r = dqn_patrol.train(['variant=dqn', 'train.max_env_steps=600'], run_dir='runs/quick')\n"
        "p = dqn_patrol.load_policy('runs/quick')\n"
        "obs, _ = p.env.reset(options={'restart': True})\n"
        "print(r.metrics['env_steps'], p.act(obs) in range(4), dqn_patrol.evaluate('runs/quick')['episodes'])\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["600", "True", "1"]
    lines = proc.stderr.splitlines()  # the CLI's start and end lines, through logging (nothing configured it)
    assert lines[0].startswith("dqn: constant mu = 0, seed 0, ring30") and "runs/quick" in lines[0]
    assert any(line.startswith("dqn seed 0: greedy patrol ") for line in lines)


def test_mu_0_5_and_variant_mu05_are_one_run(tmp_path):
    """The constant mu = 0.5 and Table 2's mu05 column are one config: either command reports the other's run."""
    over = ["train.max_env_steps=400", "train.stop_on_loop=false"]
    first = dqn_patrol.train(["mu=0.5", *over], run_dir=tmp_path / "run")
    again = dqn_patrol.train(["variant=mu05", *over], run_dir=tmp_path / "run")
    assert again.metrics == first.metrics and first.metrics["variant"] == "mu05"
