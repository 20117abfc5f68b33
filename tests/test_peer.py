"""The comparison with SB3's DQN (experiments/peer.py, experiments/peer_sb3.py): the report builder on synthetic
runs.csv files, the settings SB3 gets from the project's config, and (where stable-baselines3 is installed) a short
SB3 run measured as the project measures its own."""

from __future__ import annotations

import importlib.util

import pytest

from dqn_patrol.analysis.stats import seeds_for_noninferiority, tost_proportions
from dqn_patrol.config import ConfigError, compose_run
from experiments import peer, peer_sb3

HAS_SB3 = importlib.util.find_spec("stable_baselines3") is not None
META = {"design": "abc1234", "cpu": "test CPU", "versions": "v", "wall": "1 min", "command": "python -m x"}


def _rows(side: str, completed: int, firsts: list[int | None], budget: int = 60000) -> list[dict[str, object]]:
    return [
        {
            "side": side,
            "seed": s,
            "budget_env_steps": budget,
            "env_steps": budget,
            "learning_steps": (budget - 200) // 5,
            "episodes": 100,
            "first_greedy_loop_env_step": f,
            "first_greedy_loop_learn_step": None if f is None else (f - 200) // 5,
            "final_greedy_completed": s < completed,
            "final_greedy_segments": 16 if s < completed else 3,
            "final_greedy_end": "loop completed" if s < completed else "collision",
            "wall_s": 1.5,
        }
        for s, f in enumerate(firsts)
    ]


def _roundtrip(tmp_path, rows):
    peer.write_csv(rows, tmp_path / "runs.csv")
    return peer.read_csv(tmp_path / "runs.csv")


def test_report_of_equal_sides_meets_the_goal(tmp_path):
    firsts = [10000 + 1000 * s for s in range(20)]
    rows = _roundtrip(tmp_path, _rows("project", 20, firsts) + _rows("sb3", 20, firsts[::-1]))
    text = peer.build_report(rows, META, resamples=300)
    assert "| project (dqn_patrol) | 20 | 20/20 (100%)" in text
    assert "**met**" in text and "Where the goal is missed" not in text
    assert "abc1234" in text and "test CPU" in text
    a = peer.analyse(rows, resamples=300)
    assert a["goal"] and a["completion"].equivalent and a["ratio"].estimate == pytest.approx(1.0)
    assert a["completion"] == tost_proportions(20, 20, 20, 20, peer.COMPLETION_MARGIN, peer.ALPHA)


def test_report_of_a_worse_project_says_where_and_by_how_much(tmp_path):
    slow = [40000 + 1000 * s if s < 12 else None for s in range(20)]  # 8 runs never loop: censored
    fast = [10000 + 500 * s for s in range(20)]
    rows = _roundtrip(tmp_path, _rows("project", 6, slow) + _rows("sb3", 19, fast))
    a = peer.analyse(rows, resamples=300)
    assert not a["goal"] and not a["completion"].above_low and not a["ratio"].below_high
    assert a["arms"]["project"]["looped"] == 12 and a["arms"]["project"]["lost"] == 6  # looped, lost by the end
    text = peer.build_report(rows, META, resamples=300)
    assert "**not met**" in text
    c = a["completion"]
    assert f"lower end {c.interval[0]:+.3f} is {c.margin[0] - c.interval[0]:.3f} below the margin" in text
    assert "the difference itself is past the margin" in text  # 6/20 - 19/20 = -0.65
    assert "the ratio itself is past the margin" in text


def test_report_of_a_noisy_tie_says_the_seeds_are_too_few(tmp_path):
    firsts = [10000 + 1000 * s for s in range(20)]
    rows = _roundtrip(tmp_path, _rows("project", 9, firsts) + _rows("sb3", 10, firsts))
    text = peer.build_report(rows, META, resamples=300)
    need = seeds_for_noninferiority(9, 20, 10, 20, peer.COMPLETION_MARGIN)
    assert "too few seeds for this spread" in text and f"about {need} seeds a side" in text


def test_report_names_an_undefined_ratio(tmp_path):
    never = [None] * 4
    rows = _roundtrip(tmp_path, _rows("project", 0, never, 3000) + _rows("sb3", 0, never, 3000))
    text = peer.build_report(rows, META, resamples=100)
    assert "| undefined |" in text and "both medians are held by runs that never looped" in text


def test_read_csv_refuses_bad_input_in_one_line(tmp_path):
    rows = _rows("project", 1, [5000, None])
    peer.write_csv(rows, tmp_path / "runs.csv")
    text = (tmp_path / "runs.csv").read_text()
    (tmp_path / "bad.csv").write_text(text.replace("project", "rllib"))
    with pytest.raises(ValueError, match=r"line 2: side='rllib'"):
        peer.read_csv(tmp_path / "bad.csv")
    (tmp_path / "cols.csv").write_text(text.replace("wall_s", "wall"))
    with pytest.raises(ValueError, match="missing columns wall_s"):
        peer.read_csv(tmp_path / "cols.csv")
    with pytest.raises(ValueError, match="each side needs at least 2"):
        peer.analyse(_rows("project", 1, [5000, None]) + _rows("sb3", 1, [5000]))


def test_cli_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exit_:
        peer.main(["--seeds", "1"])
    assert exit_.value.code == 2 and "--seeds must be >= 2" in capsys.readouterr().err


def test_design_states_the_constants_the_script_tests():
    design = peer.DESIGN.read_text()
    assert f"±{peer.COMPLETION_MARGIN}" in design
    assert f"[{peer.RATIO_MARGIN[0]}, {peer.RATIO_MARGIN[1]:g}]" in design
    assert f"{peer.BUDGET:,} env steps" in design and f"train.max_env_steps={peer.BUDGET}" in design
    assert f"alpha = {peer.ALPHA}" in design
    for override in peer.SETTINGS:
        assert override in design


def test_sb3_gets_the_projects_settings():
    cfg, _ = compose_run(peer.overrides(peer.BUDGET))
    peer_sb3.check_mappable(cfg)
    kw = peer_sb3.sb3_kwargs(cfg, seed=3)
    assert kw["exploration_initial_eps"] == kw["exploration_final_eps"] == pytest.approx(0.1)  # P(greedy) 0.9
    assert kw["target_update_interval"] == 1000 and kw["train_freq"] == (5, "step")  # 200 learning steps x 5
    assert (kw["learning_rate"], kw["gamma"], kw["batch_size"], kw["buffer_size"]) == (0.01, 0.9, 32, 20000)
    assert kw["max_grad_norm"] == 10 and kw["learning_starts"] == 200 and kw["seed"] == 3
    policy = kw["policy_kwargs"]
    assert policy["net_arch"] == [64, 64] and policy["optimizer_kwargs"] == {"alpha": 0.9, "eps": 1e-8}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("agent.double=true", "agent.double=True: SB3's DQN side needs agent.double=False"),
        ("agent.loss=mse", "agent.loss=mse: SB3's DQN side needs agent.loss=huber"),
        ("agent.max_grad_norm=null", "agent.max_grad_norm=null"),
    ],
)
def test_unmappable_settings_are_one_line_errors(override, message):
    cfg, _ = compose_run([*peer.overrides(peer.BUDGET), override])
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")) as err:
        peer_sb3.check_mappable(cfg)
    assert "\n" not in str(err.value)


@pytest.mark.skipif(not HAS_SB3, reason="stable-baselines3 (the bench extra) is not installed")
def test_a_short_sb3_run_counts_steps_as_the_project_does():
    cfg, _ = compose_run(peer.overrides(600))
    r = peer_sb3.run(cfg, seed=0)
    assert r["env_steps"] == 600 and r["learning_steps"] == (600 - 200) // 5  # the project's count at 600
    assert r["greedy_checks"] >= 1 and r["episodes"] >= r["greedy_checks"]
    assert set(peer.COLUMNS) <= set(r) and r["final_greedy_end"] in ("loop completed", "collision", "step cap", "cycle")
