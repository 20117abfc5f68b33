"""One-line errors, exact determinism, kill-safe and interrupt-safe resume (docs/reliability.md)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from dqn_patrol.config import compose_config
from dqn_patrol.run.checkpoint import load_checkpoint, save_checkpoint
from dqn_patrol.train import CHECKPOINT_FORMAT, Training, TrainingError
from tests.conftest import PYTHON, ROOT

TIME_KEYS = ("operation_time_s", "first_greedy_loop_time_s")


def train_cli(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [PYTHON, "-m", "dqn_patrol.train", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def assert_one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0]


def assert_precheck_error(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> None:
    """What the CLI does before Hydra starts (dqn_patrol.train.precheck), in this process: exit 2 and one line."""
    from dqn_patrol.train import precheck

    with pytest.raises(SystemExit) as stop:
        precheck(argv)
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for needle in needles:
        assert needle in lines[0]


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("mu=1.5", "mu=1.5"),
        ("mu=-0.1", "mu=-0.1"),
        ("mu=abc", "mu"),
        ("variant=foo", "variant=foo"),
        ("agent.batch_size=0", "agent.batch_size"),
        ("agent.lr=0", "agent.lr"),
        ("agent.lr=-0.01", "agent.lr"),
        ("agent.memory_size=-5", "agent.memory_size"),
        ("agent.gamma=1.1", "agent.gamma"),
        ("agent.epsilon_greedy=-0.5", "agent.epsilon_greedy"),
        ("train.max_episodes=-1", "train.max_episodes"),
        ("agent.nonexistent=1", "agent.nonexistent"),
        ("env.segments=0", "env.segments"),
        ("env.map=no/such/map.txt", "no/such/map.txt"),
        ("device=tpu", "device=tpu"),
        ("seed=-1", "seed=-1"),
        ("seed=4294967296", "seed=4294967296"),
        ("agent.lr=1e300", "agent.lr"),
        ("agent.memory_size=1000000000", "agent.memory_size=1000000000"),
        ("train.num_seeds=1000000", "train.num_seeds=1000000"),
        ("agent.hidden=[100000,100000]", "agent.hidden"),
        ("env.obstacles=1000000", "env.obstacles"),
        ("agent.n_step=0", "agent.n_step"),
        ("agent.loss=foo", "agent.loss=foo"),
        ("agent.tau=2", "agent.tau"),
        ("agent.max_grad_norm=-1", "agent.max_grad_norm"),
        ("agent.per_alpha=-1", "agent.per_alpha"),
        ("algo=nope", "algo=nope"),
        ("agent.distributional=qr", "agent.distributional=qr"),
        ("agent.atoms=1", "agent.atoms=1"),
        ("agent.v_max=-20", "agent.v_max=-20.0: must be a number > agent.v_min"),
        ("agent.noisy_sigma0=0", "agent.noisy_sigma0"),
        ("agent.gradient_steps=0", "agent.gradient_steps"),
        ("agent.target_update_env_steps=0", "agent.target_update_env_steps"),
        ("agent.exploration_final_eps=2", "agent.exploration_final_eps"),
        ("ablation=no_such", "ablation=no_such"),
    ],
)
def test_bad_values_get_a_one_line_error_and_no_result(tmp_path, capsys, override, needle):
    assert_refused_before_writing(tmp_path, capsys, override, needle)


def assert_refused_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, needle: str
) -> None:
    """``override`` is refused in one line naming ``needle``, before Hydra made the run directory."""
    run = tmp_path / "run"
    assert_precheck_error(capsys, [override, f"hydra.run.dir={run}"], needle)
    assert not run.exists()  # nothing half-written


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("mu=1.5", "mu=1.5"),
        pytest.param("agent.nonexistent=1", "agent.nonexistent", marks=pytest.mark.slow),  # the pre-check's tests
        pytest.param("algo=nope", "algo", marks=pytest.mark.slow),  # cover these values in-process
    ],
)
def test_the_cli_refuses_bad_values_in_one_line_without_a_traceback(tmp_path, override, needle):
    """The same check as above through a real process: the CLI runs precheck before Hydra starts."""
    run = tmp_path / "run"
    proc = train_cli(override, f"hydra.run.dir={run}")
    assert_one_line_error(proc, needle)
    assert not run.exists()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "empty"),
        ("#####\n#S..#\n####\n", "unequal length"),
        ("#####\n#S.x#\n#####\n", "unknown character"),
        ("#####\n#...#\n#####\n", "no 'S'"),
        ("#####\n#S..#\n#...#\n#####\n", "no closed loop"),
    ],
)
def test_malformed_map_files_are_refused(tmp_path, capsys, write_map, text, needle):
    path = write_map(text, "bad_map.txt")
    assert_precheck_error(capsys, [f"env.map={path}", f"hydra.run.dir={tmp_path / 'run'}"], needle, "bad_map.txt")
    assert not (tmp_path / "run").exists()


COMMON = [
    "train.max_env_steps=20000",
    "train.stop_on_loop=false",
    "train.progress=false",
    "train.checkpoint_every=1000",
]


def comparable(run: Path) -> tuple[dict, np.ndarray]:
    metrics = json.loads((run / "metrics.json").read_text())
    for key in TIME_KEYS:
        metrics.pop(key)
    return metrics, np.load(run / "losses.npy")


def tb_steps(run: Path) -> list[int]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run))
    acc.Reload()
    return [e.step for e in acc.Scalars("train/loss")]


def raw_points(run: Path) -> list[tuple[str, int]]:
    """Every (tag, step) in the raw event files, as any reader (not only TensorBoard) sees them."""
    from dqn_patrol.analysis.curves import event_points

    return event_points(run)


@pytest.mark.slow
@pytest.mark.parametrize("extra", [[], ["algo=rainbow", "train.max_env_steps=8000"]], ids=["dqn", "rainbow"])
def test_sigkill_at_any_moment_then_resume_gives_the_same_run(tmp_path, extra):
    """Killed three times, each at another moment after a checkpoint, the run resumes to the uninterrupted one: on the
    numpy fast path, and on the torch path with every part of Rainbow (its noise and noise stream included)."""
    common = [*COMMON, *extra]
    ref = tmp_path / "ref"
    assert train_cli(*common, f"hydra.run.dir={ref}").returncode == 0
    run = tmp_path / "killed"
    args = [PYTHON, "-m", "dqn_patrol.train", *common, f"hydra.run.dir={run}"]
    killed_mid_run = 0
    for delay in (0.0, 0.13, 0.37):  # three kills, each at a different moment after a checkpoint
        proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 120
        ckpt = run / "checkpoint.pt"
        start_mtime = ckpt.stat().st_mtime_ns if ckpt.exists() else 0
        while time.time() < deadline and proc.poll() is None:
            if ckpt.exists() and ckpt.stat().st_mtime_ns != start_mtime:
                break
            time.sleep(0.01)
        time.sleep(delay)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        killed_mid_run += proc.returncode == -signal.SIGKILL and not (run / "metrics.json").exists()
    assert killed_mid_run >= 2  # the kills really landed mid-run
    final = train_cli(*common, f"hydra.run.dir={run}")
    assert final.returncode == 0, final.stderr
    m_ref, l_ref = comparable(ref)
    m_run, l_run = comparable(run)
    assert m_run == m_ref
    np.testing.assert_array_equal(l_run, l_ref)
    steps = tb_steps(run)
    assert steps == tb_steps(ref) and len(steps) == len(set(steps))
    points = raw_points(run)
    assert sorted(points) == sorted(raw_points(ref)) and len(points) == len(set(points))  # raw files too


@pytest.mark.slow  # trains 20,000 steps three times (make test-all, and so CI, runs it)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_saves_says_how_to_continue_and_the_same_command_continues_exactly(tmp_path, sig):
    common = ["train.max_env_steps=20000", "train.stop_on_loop=false", "train.progress=false"]  # no checkpoint_every
    ref = tmp_path / "ref"
    assert train_cli(*common, f"hydra.run.dir={ref}").returncode == 0
    run = tmp_path / "run"
    args = [PYTHON, "-m", "dqn_patrol.train", *common, f"hydra.run.dir={run}"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(run.glob("events.out.tfevents.*")):  # training has started
        time.sleep(0.01)
    time.sleep(0.3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, (proc.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"interrupted ({signal.Signals(sig).name}) at env step"), err
    assert str(run / "checkpoint.pt") in lines[0] and "run the same command to continue" in lines[0]
    assert not (run / "metrics.json").exists() and "Traceback" not in err
    again = train_cli(*common, f"hydra.run.dir={run}")
    assert again.returncode == 0 and "resuming" in again.stderr, again.stderr
    m_ref, l_ref = comparable(ref)
    m_run, l_run = comparable(run)
    assert m_run == m_ref
    np.testing.assert_array_equal(l_run, l_ref)
    assert tb_steps(run) == tb_steps(ref)


@pytest.mark.slow
def test_the_same_signal_twice_at_once_is_one_request_and_the_run_saves(tmp_path):
    # At a job's time limit Slurm sends SIGTERM to the job step and to the job, a few ms apart.
    run = tmp_path / "run"
    args = [PYTHON, "-m", "dqn_patrol.train", "train.max_env_steps=20000", "train.stop_on_loop=false",
            "train.progress=false", f"hydra.run.dir={run}"]  # fmt: skip
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(run.glob("events.out.tfevents.*")):
        time.sleep(0.01)
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, (proc.returncode, err)
    assert err.strip().startswith("interrupted (SIGTERM) at env step") and "saved in" in err, err
    assert (run / "checkpoint.pt").exists() and not (run / "metrics.json").exists()


def test_finished_run_is_not_retrained(tmp_path):
    run = tmp_path / "run"
    args = ["train.max_env_steps=500", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    before = (run / "metrics.json").read_text()
    again = train_cli(*args)
    assert again.returncode == 0 and "already finished" in again.stderr
    assert (run / "metrics.json").read_text() == before


@pytest.mark.slow
def test_corrupt_checkpoint_gets_a_clear_error(tmp_path):
    run = tmp_path / "run"
    args = ["train.max_env_steps=500", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    ckpt = run / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:1000])  # truncated
    (run / "metrics.json").unlink()
    proc = train_cli(*args)
    assert_one_line_error(proc, str(ckpt), "corrupt or truncated")
    assert not (run / "metrics.json").exists()


def test_evaluating_a_file_that_is_no_checkpoint_says_so():
    proc = subprocess.run(
        [PYTHON, "-m", "dqn_patrol.evaluate", "README.md"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert_one_line_error(proc, "README.md is not a dqn_patrol checkpoint (a run dir's checkpoint.pt)")


@pytest.mark.slow
@pytest.mark.parametrize("batched", [False, True])
def test_checkpoint_of_another_version_is_refused(tmp_path, batched):
    """A run dir from an older dqn_patrol (another checkpoint format) is never reported as finished here."""
    run = tmp_path / "run"
    args = ["train.max_env_steps=300", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    args += ["train.num_seeds=2"] if batched else []
    assert train_cli(*args).returncode == 0
    ckpt = run / ("seed0" if batched else "") / "checkpoint.pt"
    state = load_checkpoint(ckpt)
    save_checkpoint(ckpt, {**state, "format": CHECKPOINT_FORMAT - 1})
    before = (ckpt.parent / "metrics.json").read_text()
    proc = train_cli(*args)
    assert_one_line_error(proc, str(ckpt), f"format {CHECKPOINT_FORMAT - 1}", "another version")
    assert (ckpt.parent / "metrics.json").read_text() == before  # nothing rewritten


def test_resume_with_another_config_is_refused(tmp_path):
    run = tmp_path / "run"
    base = ["train.stop_on_loop=false", "train.progress=false", "train.checkpoint_every=100", f"hydra.run.dir={run}"]
    assert train_cli("train.max_env_steps=300", *base).returncode == 0
    (run / "metrics.json").unlink()
    proc = train_cli("train.max_env_steps=300", "agent.lr=0.02", *base)
    assert_one_line_error(proc, "agent.lr")


def test_non_finite_loss_stops_with_the_learning_step(tmp_path, monkeypatch):
    cfg = compose_config(["train.max_env_steps=2000", "train.stop_on_loop=false", "train.progress=false"])
    cfg.train.checkpoint_every = 100
    trainer = Training(cfg, tmp_path)
    real_learn = trainer.learner.learn

    def learn(batch, weights=None):
        result = real_learn(batch, weights)
        if trainer.learner.learn_steps == 30:
            result.losses[:] = np.nan
        return result

    monkeypatch.setattr(trainer.learner, "learn", learn)
    with pytest.raises(TrainingError, match="learning step 30"):
        trainer.run()
    assert (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "metrics.json").exists()


def test_nan_from_a_diverging_run_exits_cleanly(tmp_path):
    run = tmp_path / "run"
    proc = train_cli("agent.lr=1e30", "agent.optimizer=sgd", "train.progress=false", f"hydra.run.dir={run}")
    assert_one_line_error(proc, "learning step")
    assert not (run / "metrics.json").exists()


@pytest.mark.slow
def test_run_killed_before_any_checkpoint_restarts_and_says_so(tmp_path):
    run = tmp_path / "run"
    args = [
        "train.max_env_steps=800",
        "train.stop_on_loop=false",
        "train.progress=false",
        "train.log_every=50",
        "train.log_stats_every=50",
    ]
    args.append(f"hydra.run.dir={run}")
    assert train_cli(*args).returncode == 0
    first = comparable(run)
    (run / "metrics.json").unlink()  # what a SIGKILL before the end leaves without train.checkpoint_every
    (run / "checkpoint.pt").unlink()
    again = train_cli(*args)
    assert again.returncode == 0 and "starting again from scratch" in again.stderr
    second = comparable(run)
    assert second[0] == first[0]
    np.testing.assert_array_equal(second[1], first[1])
    steps = tb_steps(run)
    assert len(steps) == len(set(steps))  # the first attempt's curves are purged, not duplicated


@pytest.mark.parametrize(
    "sweep_args",
    [
        ["agent.lr=0.01,-1"],
        ["variant=dqn,nope"],
        ["agent.lr=0.01", "env.segments=range(-1,2)"],
        ["seed=0,1", "agent.optimizer=rmsprop,adamw"],
        ["agent.lr=interval(-1,-0.5)"],  # a tuner's range that no trial could run with
        ["mu=tag(log, interval(0.01,2))"],
    ],
)
def test_a_bad_value_inside_a_multirun_is_refused_in_one_line_before_any_job(tmp_path, capsys, sweep_args):
    sweep = tmp_path / "sweep"
    assert_precheck_error(capsys, ["-m", *sweep_args, "train.progress=false", f"hydra.sweep.dir={sweep}"])
    assert not sweep.exists()
    if sweep_args == ["agent.lr=0.01,-1"]:  # and through a real process, with Hydra's launcher
        proc = train_cli("-m", *sweep_args, "train.progress=false", f"hydra.sweep.dir={sweep}")
        assert_one_line_error(proc, "agent.lr=-1")
        assert not sweep.exists()


def test_a_tuners_range_is_checked_at_both_ends():
    from dqn_patrol.train import sweep_checks

    jobs = sweep_checks(["seed=0", "agent.lr=tag(log, interval(0.001,0.1))"])
    assert jobs == [["seed=0", "agent.lr=0.001"], ["seed=0", "agent.lr=0.1"]]


@pytest.mark.slow
@pytest.mark.parametrize(("lrs", "good", "bad"), [("0.01,1e30", "0", "1"), ("1e30,0.01", "1", "0")])
def test_one_failing_job_of_a_multirun_does_not_lose_the_others(tmp_path, lrs, good, bad):
    sweep = tmp_path / "sweep"
    proc = train_cli(
        "-m",
        f"agent.lr={lrs}",
        "train.max_env_steps=300",
        "train.stop_on_loop=false",
        "train.progress=false",
        f"hydra.sweep.dir={sweep}",
        "hydra.sweep.subdir=${hydra.job.num}",
    )
    assert proc.returncode != 0  # the sweep reports its failure (a loss that overflows)...
    assert "loss became" in proc.stderr
    assert (sweep / good / "metrics.json").is_file()  # ...and the good job's results are there
    assert not (sweep / bad / "metrics.json").exists()


def test_cuda_where_there_is_none_is_refused_in_one_line_and_a_batch_may_use_one(monkeypatch):
    """device=cuda on a machine without CUDA names the key; where CUDA exists (as if), a batch of seeds is accepted:
    the torch path stacks the K seeds on any device."""
    import torch

    from dqn_patrol.config import ConfigError, validate

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"^device=cuda: CUDA is not available here; use device=cpu$"):
        validate(compose_config(["device=cuda", "train.num_seeds=4"]))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    validate(compose_config(["device=cuda", "train.num_seeds=4"]))


class _Payload:
    """Unpickling this runs code (as a crafted checkpoint would): it creates the file named in it."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_loading_a_run_dir_never_executes_code_from_it(tmp_path):
    """A crafted checkpoint.pt is refused in one line by resume and by evaluate; its payload never runs."""
    run = tmp_path / "run"
    args = ["train.max_env_steps=300", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    marker = tmp_path / "pwned"
    state = load_checkpoint(run / "checkpoint.pt")
    save_checkpoint(run / "checkpoint.pt", {**state, "extra": _Payload(str(marker))})  # a valid checksum, too
    (run / "metrics.json").unlink()
    assert_one_line_error(train_cli(*args), "checkpoint.pt", "refusing to load")
    proc = subprocess.run([PYTHON, "-m", "dqn_patrol.evaluate", str(run)], cwd=ROOT, capture_output=True, text=True)
    assert_one_line_error(proc, "refusing to load")
    assert not marker.exists()


@pytest.mark.slow
def test_a_second_writer_of_a_run_dir_is_refused(tmp_path):
    """While a run trains in a dir, a second run on it is refused in one line; the first finishes untouched."""
    run, ref = tmp_path / "run", tmp_path / "ref"
    # long enough that the first still trains when the second, which pays Python's and Hydra's start, tries
    args = ["train.max_env_steps=150000", "train.stop_on_loop=false", "train.progress=false"]
    first = subprocess.Popen([PYTHON, "-m", "dqn_patrol.train", *args, f"hydra.run.dir={run}"], cwd=ROOT)
    deadline = time.time() + 120
    while not any(run.glob("events.out.tfevents.*")) and time.time() < deadline:  # the first one is training
        time.sleep(0.05)
    hydra_config = (run / ".hydra" / "config.yaml").read_text()
    second = train_cli(*args[:1], "agent.lr=0.02", "train.progress=false", f"hydra.run.dir={run}")
    assert first.poll() is None, "the first run ended before the second tried: nothing was tested"
    assert_one_line_error(second, str(run), "another process")
    assert first.wait(timeout=300) == 0
    assert (run / ".hydra" / "config.yaml").read_text() == hydra_config  # the second wrote nothing there
    assert train_cli(*args, f"hydra.run.dir={ref}").returncode == 0
    assert comparable(run)[0] == comparable(ref)[0]


def test_a_failed_write_leaves_no_temp_file(tmp_path):
    from dqn_patrol.run.checkpoint import write_json

    with pytest.raises(TypeError):
        write_json(tmp_path / "m.json", {"x": object()})  # fails halfway, as a full disk would
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("override", ["+train.max_env_step=5", "+agent.foo=1", "~seed"])
def test_adding_or_deleting_config_keys_is_refused(tmp_path, capsys, override):
    argv = [override, "train.max_env_steps=300", f"hydra.run.dir={tmp_path / 'run'}"]
    assert_precheck_error(capsys, argv, override, "cannot be added or deleted")
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_finished_rerun_repairs_edited_results(tmp_path):
    """metrics.json or losses.npy edited or truncated after the run: the rerun restores them from the checkpoint."""
    run = tmp_path / "run"
    args = ["train.max_env_steps=500", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    metrics, losses = (run / "metrics.json").read_text(), (run / "losses.npy").read_bytes()
    (run / "metrics.json").write_text(metrics.replace('"seed": 0', '"seed": 7'))
    (run / "losses.npy").write_bytes(losses[:100])
    again = train_cli(*args)
    assert again.returncode == 0 and "rewritten" in again.stderr
    assert (run / "metrics.json").read_text() == metrics and (run / "losses.npy").read_bytes() == losses


def test_a_map_file_with_a_byte_order_mark_loads(tmp_path, write_map):
    from dqn_patrol.env.maps import load_map
    from tests.conftest import SMALL_RING

    plain_path = write_map(SMALL_RING, "plain.txt")
    plain = load_map(str(plain_path))
    path = tmp_path / "bom.txt"
    path.write_bytes(b"\xef\xbb\xbf" + plain_path.read_bytes())
    assert np.array_equal(load_map(str(path)).grid, plain.grid)


def test_every_single_bit_flip_of_a_checkpoint_is_refused(tmp_path):
    """30 bit flips spread over the file: each one is refused (checksum), never resumed with changed numbers."""
    from dqn_patrol.run.checkpoint import CheckpointError

    run = tmp_path / "run"
    args = ["train.max_env_steps=400", "train.stop_on_loop=false", "train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    good = (run / "checkpoint.pt").read_bytes()
    rng = np.random.default_rng(0)
    for position in rng.choice(len(good) * 8, size=30, replace=False):
        bad = bytearray(good)
        bad[position // 8] ^= 1 << (position % 8)
        (tmp_path / "flipped.pt").write_bytes(bytes(bad))
        with pytest.raises(CheckpointError):
            load_checkpoint(tmp_path / "flipped.pt")


@pytest.mark.slow
def test_a_map_edited_in_place_is_not_resumed_and_a_code_change_is_said(tmp_path, write_map):
    from tests.conftest import SMALL_RING

    path = write_map(SMALL_RING, "mine.txt")
    run = tmp_path / "run"
    args = [f"env.map={path}", "env.segments=6", "train.max_env_steps=300", "train.stop_on_loop=false"]
    args += ["train.progress=false", f"hydra.run.dir={run}"]
    assert train_cli(*args).returncode == 0
    state = load_checkpoint(run / "checkpoint.pt")
    save_checkpoint(run / "checkpoint.pt", {**state, "identity": {**state["identity"], "code": "0" * 64}})
    again = train_cli(*args)
    assert again.returncode == 0 and "warning:" in again.stderr and "other dqn_patrol code" in again.stderr
    path.write_text(path.read_text().replace("#.", "##", 1))  # the same path, another map
    assert_one_line_error(train_cli(*args), "env.map", "differs from the one")


def test_a_failing_disk_gets_one_line_naming_the_file(tmp_path):
    """A write that fails (here: the run dir's files cannot be created, as on a full or read-only disk)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "losses.npy").mkdir()  # a directory where the loss curve must go: its write fails at the end
    proc = train_cli("train.max_env_steps=300", "train.progress=false", f"hydra.run.dir={run}")
    assert_one_line_error(proc, "losses.npy")
    assert not any(p.name.endswith(".tmp") for p in run.iterdir())  # the failed write left no temp file


@pytest.mark.slow
def test_the_fault_sweep_loses_no_run(tmp_path):
    """experiments.faults at a small size: every fault kind, then every run complete and every killed or
    written-beside job exact."""
    proc = subprocess.run(
        [PYTHON, "-m", "experiments.faults", "--jobs", "7", "--seeds", "2", "--steps", "800", "--every", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "runs complete: 14; lost: 0" in proc.stdout
    assert "sigkill+corrupt 1" in proc.stdout and "refused a corrupt checkpoint in one line 1" in proc.stdout
    assert "second writer refused in one line 2" in proc.stdout  # its lock file deleted, and a nested one
    assert "refused a checkpoint that is no regular file in one line 2" in proc.stdout  # a FIFO, a /dev/zero link
