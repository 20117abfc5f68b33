"""Numbers checked in float32, run dirs and flags through the pre-check, evaluate's arguments, Ctrl-C at start-up,
a closed stdout and the API's errors: one line, the right exit status, nothing written (docs/reliability.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from dqn_patrol.config import ConfigError
from tests.conftest import PYTHON, ROOT
from tests.test_reliability import assert_precheck_error, assert_refused_before_writing, train_cli
from tests.test_run_files import SHORT, finished  # noqa: F401 (the fixture)


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("agent.lr=1e-50", "agent.lr=1e-50: too small for float32"),
        ("agent.lr=1e-39", "agent.lr=1e-39: too small for float32"),  # a float32 subnormal
        ("agent.huber_delta=1e-50", "agent.huber_delta=1e-50: too small for float32"),
        ("agent.noisy_sigma0=1e-45", "agent.noisy_sigma0"),
        ("agent.per_eps=1e-50", "agent.per_eps"),
        ("agent.tau=1e-40", "agent.tau"),
        ("agent.max_grad_norm=1e-50", "agent.max_grad_norm"),
        ("agent.gamma=1e-45", "agent.gamma"),
        ("agent.rmsprop_init=1e-50", "0 is its own setting"),
        ("mu=1e-50", "mu=1e-50"),
        ("agent.v_min=-1e39", "agent.v_min"),
    ],
)
def test_values_that_vanish_or_overflow_in_float32_are_refused_like_0(tmp_path, capsys, override, needle):
    assert_refused_before_writing(tmp_path, capsys, override, needle)


@pytest.mark.parametrize("case", ["a file", "under a file", "a symlink loop", "read-only", "unquoted comma"])
def test_a_run_dir_that_cannot_be_one_is_refused_in_one_line(tmp_path, capsys, case):
    (tmp_path / "file").write_text("x")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    before = sorted(p.name for p in tmp_path.iterdir())
    if case == "read-only":
        if os.geteuid() == 0:  # root writes anywhere chmod allows: a filesystem that refuses a new dir
            target, needle = "/sys/dqn_patrol_run", "/sys/dqn_patrol_run"
        else:
            (tmp_path / "ro").mkdir(mode=0o555)
            before.append("ro")
            target, needle = str(tmp_path / "ro" / "run"), "read-only"
    else:
        target = {
            "a file": tmp_path / "file",
            "under a file": tmp_path / "file" / "run",
            "a symlink loop": tmp_path / "loop" / "run",
            "unquoted comma": f"{tmp_path}/a,b",
        }[case]
        needle = {"unquoted comma": "quote the path"}.get(case, "cannot be a run dir")
    assert_precheck_error(capsys, [*SHORT, f"hydra.run.dir={target}"], "hydra.run.dir", needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made


def test_a_quoted_comma_is_a_run_dir(tmp_path):
    run = tmp_path / "a,b"
    proc = train_cli(*SHORT, f'hydra.run.dir="{run}"')
    assert proc.returncode == 0, proc.stderr
    assert (run / "metrics.json").is_file()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["-cn", "nope"], "--config-name=nope: no such config"),
        (["--config-name=nope"], "--config-name=nope"),
        (["-cn", "config", "agent.lr=-1"], "agent.lr=-1"),
        (["-cn"], "-cn: needs a value"),
        (["-cd", "/tmp"], "-cd: not a flag"),
        (["--no-such-flag"], "--no-such-flag: not a flag"),
    ],
)
def test_hydra_flags_go_through_the_pre_check(tmp_path, capsys, argv, needle):
    run = tmp_path / "run"
    assert_precheck_error(capsys, [f"hydra.run.dir={run}", *argv], needle)
    assert not run.exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "seed=-1"),
        (["--seed", "x"], "--seed"),
        (["--out", "/no/such/dir/route.png"], "/no/such/dir"),
        (["--device", "foo"], "device=foo"),
        (["--episodes", "0"], "episodes=0"),
        (["--epsilon", "2"], "epsilon=2"),
    ],
)
def test_evaluate_s_bad_arguments_are_one_line_and_exit_2(finished, capsys, args, needle):  # noqa: F811
    from dqn_patrol.evaluate import main

    with pytest.raises(SystemExit) as stop:
        main([str(finished), *args])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


def test_evaluate_on_cuda_without_cuda_is_one_line(finished, capsys, monkeypatch):  # noqa: F811
    import torch

    from dqn_patrol.evaluate import main

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as stop:
        main([str(finished), "--device", "cuda"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == "error: device=cuda: CUDA is not available here; use device=cpu"


@pytest.mark.parametrize(
    "delay", [pytest.param(0.3, marks=pytest.mark.slow), 1.0, pytest.param(2.0, marks=pytest.mark.slow)]
)
def test_ctrl_c_while_starting_is_one_line_and_exit_130(tmp_path, delay):
    """SIGINT during the imports, the pre-check or Hydra's start: no traceback, nothing trained."""
    run = tmp_path / "run"
    args = [PYTHON, "-m", "dqn_patrol.train", *SHORT, f"hydra.run.dir={run}"]
    # SIGINT as a terminal delivers it: a child of a background job (`make test &`) would inherit it ignored
    restore = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = subprocess.Popen(
        args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore
    )
    time.sleep(delay)
    if any(run.glob("events.out.tfevents.*")):
        pytest.skip("the run had started training already (a fast machine): the run's own Ctrl-C test covers it")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (run / "metrics.json").exists()


def test_a_closed_stdout_ends_the_run_quietly_with_its_results_saved(tmp_path):
    run = tmp_path / "run"
    cmd = [PYTHON, "-m", "dqn_patrol.train", *SHORT, f"hydra.run.dir={run}"]
    train = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert train.stdout is not None
    train.stdout.readline()  # as `| head -1` reads: one line, then the reader is gone
    train.stdout.close()
    _, err = train.communicate(timeout=300)
    assert train.returncode == 0, err
    assert b"Traceback" not in err and b"BrokenPipe" not in err
    assert (run / "metrics.json").is_file() and (run / "losses.npy").is_file()


def test_the_api_raises_config_error_for_a_bad_map_and_makes_no_dir(tmp_path, write_map):
    import dqn_patrol

    bad = write_map("#####\n#S..#\n#...#\n#####\n", "bad.txt")  # no closed loop
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match=r"bad\.txt"):
        dqn_patrol.train([f"env.map={bad}", *SHORT], run_dir=run)
    assert not run.exists()
    with pytest.raises(ConfigError, match=r"agent\.lr=1e-50"):
        dqn_patrol.train(["agent.lr=1e-50", *SHORT], run_dir=run)
    assert not run.exists()


def test_the_start_up_hook_is_only_a_cli_s(tmp_path):
    """Importing dqn_patrol in a program leaves its own Ctrl-C handling as it was."""
    code = "import sys; hook = sys.excepthook; import dqn_patrol; print(sys.excepthook is hook)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "True", out.stderr


@pytest.mark.slow
def test_hydra_job_chdir_reads_a_relative_map_from_where_the_command_ran(tmp_path, write_map):
    """With hydra.job.chdir=true Hydra moves into the run dir before training; env.map=small.txt is still the
    file beside the caller, as the pre-check read it."""
    from tests.conftest import SMALL_RING

    write_map(SMALL_RING, "small.txt")
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [PYTHON, "-m", "dqn_patrol.train", "env.map=small.txt", "hydra.job.chdir=true", *SHORT]
    proc = subprocess.run([*cmd, f"hydra.run.dir={run}"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    metrics = (run / "metrics.json").read_text()
    assert '"map": "' in metrics and "small.txt" in metrics


def test_a_ctrl_c_inside_a_class_being_made_is_still_a_ctrl_c():
    """Python reports a KeyboardInterrupt raised in a descriptor's __set_name__ (dataclass fields, while torch's
    modules import) as a RuntimeError caused by it: the start-up hook recognises it by the cause."""
    from dqn_patrol.startup import _caused_by_ctrl_c

    class Interrupts:
        def __set_name__(self, owner: type, name: str) -> None:
            raise KeyboardInterrupt

    with pytest.raises(RuntimeError) as err:
        type("Made", (), {"field": Interrupts()})
    assert _caused_by_ctrl_c(err.value)
    assert not _caused_by_ctrl_c(RuntimeError("another error"))


def test_a_flag_between_overrides_is_put_before_them_for_hydra():
    """Hydra's parser refuses `seed=0 -m x=1` in a usage text; the pre-check hands Hydra its flags first."""
    from dqn_patrol.train import flags_first

    assert flags_first(["seed=0", "-m", "mu=0,0.5", "-cn", "config"]) == ["-m", "-cn", "config", "seed=0", "mu=0,0.5"]


@pytest.mark.slow
def test_a_flag_between_overrides_runs_through_the_cli(tmp_path):
    sweep = tmp_path / "sweep"
    proc = train_cli("seed=0", "-m", *SHORT, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    assert len(list(sweep.glob("**/metrics.json"))) == 1
