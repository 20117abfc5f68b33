"""Every file read from a run dir is checked before it is read, and evaluate checks what resume checks
(docs/reliability.md)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from dqn_patrol.config import compose_config
from dqn_patrol.run.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from dqn_patrol.run.resume import read_checkpoint
from tests.conftest import PYTHON, ROOT, SMALL_RING
from tests.test_reliability import assert_one_line_error, train_cli

SHORT = ["train.max_env_steps=300", "train.stop_on_loop=false", "train.progress=false"]


def evaluate_cli(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [PYTHON, "-m", "dqn_patrol.evaluate", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished run (the CLI's), copied by each test that changes it."""
    run = tmp_path_factory.mktemp("finished") / "run"
    proc = train_cli(*SHORT, f"hydra.run.dir={run}")
    assert proc.returncode == 0, proc.stderr
    return run


@pytest.fixture(scope="module")
def unfinished(tmp_path_factory) -> tuple[Path, list[str]]:
    """A run stopped at learning step 15 (env step about 275) with its checkpoint of env step 200 on disk."""
    from dqn_patrol.train import Training

    run = tmp_path_factory.mktemp("unfinished") / "run"
    overrides = [*SHORT, "train.checkpoint_every=100"]
    trainer = Training(compose_config(overrides), run)
    real_learn = trainer.learner.learn

    def learn(batch, weights=None):
        if trainer.learner.learn_steps == 15:
            raise KeyboardInterrupt  # a stop without a save, as a SIGKILL leaves the run
        return real_learn(batch, weights)

    trainer.learner.learn = learn  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        trainer.run()
    assert not load_checkpoint(run / "checkpoint.pt")["finished"]
    return run, overrides


def copy(run: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "run"
    shutil.copytree(run, dest)
    return dest


@pytest.mark.parametrize(
    "kind",
    ["fifo", *(pytest.param(k, marks=pytest.mark.slow) for k in ("link to /dev/zero", "directory", "sparse 1 TiB"))],
)
def test_a_checkpoint_that_is_no_regular_file_or_too_large_is_refused_before_it_is_read(finished, tmp_path, kind):
    run = copy(finished, tmp_path)
    ckpt = run / "checkpoint.pt"
    ckpt.unlink()
    if kind == "fifo":
        os.mkfifo(ckpt)
    elif kind == "link to /dev/zero":
        ckpt.symlink_to("/dev/zero")
    elif kind == "directory":
        ckpt.mkdir()
    else:
        with open(ckpt, "wb") as fh:
            fh.truncate(1 << 40)  # no block written: a hole, as a crafted file can be
    (run / "metrics.json").unlink()
    proc = train_cli(*SHORT, f"hydra.run.dir={run}")  # never blocks: the subprocess' timeout would fail it
    assert_one_line_error(proc, str(ckpt))
    assert not (run / "metrics.json").exists()
    evaluated = evaluate_cli(str(run))
    assert_one_line_error(evaluated, str(ckpt) if kind != "directory" else str(run))


@pytest.mark.parametrize(
    "name",
    [
        "metrics.json",
        *(pytest.param(n, marks=pytest.mark.slow) for n in ("losses.npy", "train.log", "events.out.tfevents.0")),
    ],
)
def test_a_run_file_swapped_for_a_fifo_or_a_dir_is_named_in_one_line(finished, tmp_path, name):
    """A finished run's rerun reads its results and appends to train.log: a FIFO there would block it forever."""
    run = copy(finished, tmp_path)
    path = run / name
    path.unlink(missing_ok=True)
    os.mkfifo(path)
    assert_one_line_error(train_cli(*SHORT, f"hydra.run.dir={run}"), str(path), "FIFO")
    path.unlink()
    path.mkdir()
    proc = train_cli(*SHORT, f"hydra.run.dir={run}")
    assert_one_line_error(proc, str(path), "directory")
    assert ".tmp" not in proc.stderr  # the file is named, not the temporary one


def test_a_failed_write_names_the_file_not_its_temporary(tmp_path):
    from dqn_patrol.run.checkpoint import write_json

    (tmp_path / "metrics.json").mkdir()
    with pytest.raises(OSError) as err:
        write_json(tmp_path / "metrics.json", {"x": 1})
    assert err.value.filename == str(tmp_path / "metrics.json")
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def malformed(state: dict, change: str) -> dict:
    seed = state["seeds"]["0"]
    if change == "weight shape":
        seed["agent"]["eval_net"]["hidden0.weight"] = torch.zeros(3, 3)
    elif change == "weight dtype":
        w = seed["agent"]["eval_net"]["hidden0.weight"]
        seed["agent"]["eval_net"]["hidden0.weight"] = w.double()
    elif change == "replay rows a list":
        seed["replay"]["rows"] = seed["replay"]["rows"].tolist()[:3]
    elif change == "replay larger than its capacity":
        rows = seed["replay"]["rows"]
        seed["replay"]["rows"] = np.zeros((20001, rows.shape[1]), np.float32)
        seed["replay"]["size"] = 20001
    elif change == "losses a string":
        seed["progress"]["losses"] = "0.1,0.2"
    elif change == "an extra key":
        seed["agent"]["extra"] = 1
    elif change == "env_steps missing":
        del state["env_steps"]
    elif change == "deep nesting":
        nested: list = []
        for _ in range(200):
            nested = [nested]
        seed["progress"]["window"] = {"loss": nested}
    elif change == "another seed":
        state["seeds"] = {"7": seed}
    elif change == "identity a string":
        state["identity"] = "ring30"
    return state


CHANGES = [
    "weight shape",
    "weight dtype",
    "replay rows a list",
    "replay larger than its capacity",
    "losses a string",
    "an extra key",
    "env_steps missing",
    "deep nesting",
    "another seed",
    "identity a string",
]


@pytest.mark.parametrize("change", CHANGES)
def test_a_checkpoint_with_a_valid_checksum_but_malformed_content_is_refused(unfinished, tmp_path, change):
    source, overrides = unfinished
    run = copy(source, tmp_path)
    ckpt = run / "checkpoint.pt"
    save_checkpoint(ckpt, malformed(load_checkpoint(ckpt), change))
    with pytest.raises(CheckpointError, match=re.escape(str(ckpt))):
        read_checkpoint(ckpt, compose_config(overrides), run)


@pytest.mark.slow  # make test: the same checks in-process (the malformed-content cases above)
def test_a_malformed_checkpoint_is_one_line_through_the_cli(unfinished, tmp_path):
    source, overrides = unfinished
    run = copy(source, tmp_path)
    ckpt = run / "checkpoint.pt"
    save_checkpoint(ckpt, malformed(load_checkpoint(ckpt), "replay rows a list"))
    assert_one_line_error(train_cli(*overrides, f"hydra.run.dir={run}"), str(ckpt), "replay/rows")


def test_evaluate_refuses_an_unfinished_run_unless_asked_and_then_says_its_env_step(unfinished, capsys):
    from dqn_patrol.evaluate import main

    run, _ = unfinished
    with pytest.raises(SystemExit) as stop:
        main([str(run), "--out", str(run.parent / "route.png")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "still training" in err[0] and "env step 200" in err[0] and "--unfinished" in err[0]
    main([str(run), "--unfinished", "--out", str(run.parent / "route.png")])
    out = capsys.readouterr()
    assert json.loads(out.out)["unfinished_at_env_step"] == 200
    assert "env step 200" in out.err


@pytest.mark.slow
def test_evaluate_refuses_a_map_edited_since_training(tmp_path, write_map):
    path = write_map(SMALL_RING, "mine.txt")
    run = tmp_path / "run"
    assert train_cli(f"env.map={path}", "env.segments=6", *SHORT, f"hydra.run.dir={run}").returncode == 0
    assert evaluate_cli(str(run)).returncode == 0
    path.write_text(path.read_text().replace("#.", "##", 1))  # the same path, another map
    assert_one_line_error(evaluate_cli(str(run)), "env.map", "differs from the one")


@pytest.mark.slow
def test_a_run_started_with_events_in_tb_keeps_them_there_and_they_are_checked(finished, tmp_path):
    """Event files lie in the run dir (TensorBoard names the run by it); a run dir of an earlier version has them
    in tb/, where its resume keeps writing, and which is checked as the run dir's own are."""
    from dqn_patrol.run.record import events_dir

    run = copy(finished, tmp_path)
    assert events_dir(run) == run
    (run / "tb").mkdir()
    assert events_dir(run) == run / "tb"
    os.mkfifo(run / "tb" / "events.out.tfevents.1")
    assert_one_line_error(train_cli(*SHORT, f"hydra.run.dir={run}"), str(run / "tb" / "events.out.tfevents.1"), "FIFO")
