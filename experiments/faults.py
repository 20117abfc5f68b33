"""``python -m experiments.faults``: a sweep of batched jobs with faults injected, then rerun until complete.

J jobs of S seeds each (J x S runs, 200 by default) train with ``train.checkpoint_every``; every few jobs gets
a fault: a SIGKILL mid-run, a SIGKILL followed by a corrupted checkpoint, a full disk (a small tmpfs mounted
on the job's dir, where the machine allows it: root on Linux), a second writer of the job's dir after its lock
file is deleted, a nested writer (a single run in a seed dir of the running batch), a SIGKILL followed by the
checkpoint swapped for a FIFO or a link to /dev/zero, or a SIGKILL inside the final writes (just after the first
finished checkpoint, losses.npy or metrics.json, in turn). The second writers must be refused in one line while the
job trains on. The sweep is then run again as it is; a job whose checkpoint is refused (corrupt, or not a regular
file) is deleted as its one-line error says and run once more. Printed: runs expected, faults injected, what each
pass did, runs lost (0 expected), and, for every job killed or written beside, whether its runs equal a clean run
of the same job in every metric but the times, in the loss curve and in every TensorBoard point.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.final_kill import FINAL_WRITES

KINDS = (
    "none",
    "sigkill",
    "sigkill+corrupt",
    "disk full",
    "lock deleted",
    "nested writer",
    "sigkill+fifo",
    "sigkill+devzero",
    "sigkill in final writes",
)
# jobs whose runs must equal a clean run's: metrics, loss curves and every TensorBoard point
EXACT = ("sigkill", "lock deleted", "nested writer", "sigkill in final writes")
TIMES = ("operation_time_s", "first_greedy_loop_time_s")


def job_args(j: int, seeds: int, steps: int, run_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "dqn_patrol.train",
        "variant=dqn",
        f"seed={j * seeds}",
        f"train.num_seeds={seeds}",
        f"train.max_env_steps={steps}",
        "train.stop_on_loop=false",
        f"train.checkpoint_every={max(steps // 6, 1)}",
        "train.progress=false",
        f"hydra.run.dir={run_dir}",
    ]


def run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, timeout=600)


def kill_mid_run(args: list[str], run_dir: Path, rng: np.random.Generator) -> bool:
    """Start the job and SIGKILL it a moment after a checkpoint; True if it was killed before finishing."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt, deadline = run_dir / "checkpoint.pt", time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        if ckpt.exists() and ckpt.stat().st_size > 0:
            break
        time.sleep(0.01)
    time.sleep(float(rng.uniform(0.0, 0.4)))
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return proc.returncode == -signal.SIGKILL


def second_writer(args: list[str], run_dir: Path, nested: bool) -> bool:
    """While the job trains, delete its lock files and start a second writer of its dir (``nested``: a single run
    in its first seed's dir); True if that writer was refused in one line and the job then finished."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline and not (run_dir / "checkpoint.pt").exists():
        time.sleep(0.01)
    still = proc.poll() is None
    if still:
        os.kill(proc.pid, signal.SIGSTOP)  # held mid-run, its locks with it, however long the second one starts
    for lock in run_dir.glob(".lock*"):
        lock.unlink()
    dropped = ("hydra.run.dir=", "train.num_seeds=") if nested else ("hydra.run.dir=",)
    other = [a for a in args if not a.startswith(dropped)]
    seed = next(a for a in args if a.startswith("seed=")).split("=")[1]
    where = run_dir / f"seed{seed}" if nested else run_dir
    second = run([*other, f"hydra.run.dir={where}"])
    if still:
        os.kill(proc.pid, signal.SIGCONT)
    refused = second.returncode == 2 and "another process" in second.stderr and "Traceback" not in second.stderr
    return proc.wait() == 0 and refused and still


def can_mount() -> bool:
    """Whether a small tmpfs can be mounted here (root on Linux, allowed by the sandbox): tried once."""
    if not (sys.platform.startswith("linux") and os.geteuid() == 0 and shutil.which("mount")):
        return False
    probe = Path(tempfile.mkdtemp())
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)], capture_output=True)
    if ok.returncode == 0:
        subprocess.run(["umount", str(probe)], check=True)
    probe.rmdir()
    return ok.returncode == 0


def complete(run_dir: Path, seeds: int, first_seed: int) -> list[Path]:
    """The seed dirs of a job that hold a finished, consistent run (metrics.json and its loss curve)."""
    good = []
    for s in range(first_seed, first_seed + seeds):
        d = run_dir / f"seed{s}"
        try:
            m = json.loads((d / "metrics.json").read_text())
            losses = np.load(d / "losses.npy")
        except (OSError, ValueError):
            continue
        if len(losses) == m["total_training_steps"] and m["seed"] == s:
            good.append(d)
    return good


def kill_in_final_writes(args: list[str], write: str) -> bool:
    """Run the job with the first of its end's writes ``write`` followed by a SIGKILL (experiments.final_kill);
    True if it was killed there."""
    proc = subprocess.run([args[0], "-m", "experiments.final_kill", write, *args[3:]], capture_output=True, timeout=600)
    return proc.returncode == -signal.SIGKILL


def same_runs(a: Path, b: Path) -> bool:
    from dqn_patrol.analysis.curves import event_points

    for d in sorted(p.name for p in b.glob("seed*")):
        if sorted(event_points(a / d)) != sorted(event_points(b / d)):
            return False
        ma, mb = (json.loads((x / d / "metrics.json").read_text()) for x in (a, b))
        if {k: v for k, v in ma.items() if k not in TIMES} != {k: v for k, v in mb.items() if k not in TIMES}:
            return False
        if not np.array_equal(np.load(a / d / "losses.npy"), np.load(b / d / "losses.npy")):
            return False
    return True


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.faults", description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=50)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3000, help="env steps per run")
    parser.add_argument("--every", type=int, default=2, help="a fault every EVERY jobs")
    parser.add_argument("--out", type=Path, default=None, help="sweep dir (default: a temporary one, removed)")
    args = parser.parse_args(argv)
    root = args.out or Path(tempfile.mkdtemp(prefix="dqn_patrol_faults_"))
    rng = np.random.default_rng(0)
    mountable = can_mount()
    plan = []  # (job index, fault kind)
    for j in range(args.jobs):
        kind = KINDS[1 + (j // args.every) % (len(KINDS) - 1)] if j % args.every == args.every - 1 else "none"
        if kind == "disk full" and not mountable:
            kind = "sigkill"
        plan.append((j, kind))
    expected = args.jobs * args.seeds
    started = time.time()
    faults = {k: 0 for k in KINDS[1:]}
    first_pass: dict[str, int] = {}
    mounted: list[Path] = []
    for j, kind in plan:
        run_dir = root / f"job{j}"
        a = job_args(j, args.seeds, args.steps, run_dir)
        if kind == "sigkill in final writes":
            nth = sum(k == kind for _, k in plan[:j])  # each of the end's writes in turn
            write = FINAL_WRITES[nth % len(FINAL_WRITES)]
            faults[kind] += kill_in_final_writes(a, write)
            outcome = f"killed after writing {write}"
        elif kind.startswith("sigkill"):
            faults[kind] += kill_mid_run(a, run_dir, rng)
            ckpt = run_dir / "checkpoint.pt"
            if kind == "sigkill+corrupt" and ckpt.exists():
                data = bytearray(ckpt.read_bytes())
                data[len(data) // 2] ^= 0xFF
                ckpt.write_bytes(bytes(data))
            elif kind in ("sigkill+fifo", "sigkill+devzero") and ckpt.exists():
                ckpt.unlink()
                if kind == "sigkill+fifo":
                    os.mkfifo(ckpt)
                else:
                    ckpt.symlink_to("/dev/zero")
            outcome = "killed"
        elif kind in ("lock deleted", "nested writer"):
            held = second_writer(a, run_dir, nested=kind == "nested writer")
            faults[kind] += 1
            outcome = "second writer refused in one line" if held else "second writer admitted or failed badly"
        elif kind == "disk full":
            run_dir.mkdir(parents=True)
            subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(run_dir)], check=True)
            mounted.append(run_dir)
            proc = run(a)
            one_line = proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith("error: ")
            faults[kind] += 1
            outcome = "failed in one line" if one_line and "Traceback" not in proc.stderr else "failed badly"
        else:
            proc = run(a)
            outcome = "finished" if proc.returncode == 0 else "failed badly"
        first_pass[outcome] = first_pass.get(outcome, 0) + 1
    for d in mounted:  # the disk has room again: copy what was written back onto the real disk
        keep = Path(tempfile.mkdtemp())
        shutil.copytree(d, keep / "job", dirs_exist_ok=True)
        subprocess.run(["umount", str(d)], check=True)
        shutil.copytree(keep / "job", d, dirs_exist_ok=True)
        shutil.rmtree(keep)
    second: dict[str, int] = {}
    refused = []
    for j, _ in plan:
        run_dir = root / f"job{j}"
        proc = run(job_args(j, args.seeds, args.steps, run_dir))
        if proc.returncode == 0:
            second["finished or reported"] = second.get("finished or reported", 0) + 1
        elif proc.returncode == 2 and "corrupt" in proc.stderr and "Traceback" not in proc.stderr:
            key = "refused a corrupt checkpoint in one line"
            second[key] = second.get(key, 0) + 1
            refused.append(j)
        elif proc.returncode == 2 and "not a regular file" in proc.stderr and "Traceback" not in proc.stderr:
            key = "refused a checkpoint that is no regular file in one line"
            second[key] = second.get(key, 0) + 1
            refused.append(j)
        else:
            second["failed badly"] = second.get("failed badly", 0) + 1
    for j in refused:  # as the error says: delete it, train again
        (root / f"job{j}" / "checkpoint.pt").unlink()  # a FIFO or a link is removed, not what it points to
        run(job_args(j, args.seeds, args.steps, root / f"job{j}"))
    done = sum(len(complete(root / f"job{j}", args.seeds, j * args.seeds)) for j, _ in plan)
    exact = checked = 0
    for j, kind in plan:
        if kind in EXACT:
            clean = root / "clean" / f"job{j}"
            run(job_args(j, args.seeds, args.steps, clean))
            checked += 1
            exact += same_runs(root / f"job{j}", clean)
    print(f"runs expected: {expected} ({args.jobs} jobs x {args.seeds} seeds, {args.steps} env steps each)")
    print("faults injected: " + ", ".join(f"{k} {n}" for k, n in faults.items()))
    if not mountable:
        print("disk full: not injected (no tmpfs could be mounted here); those jobs were killed instead")
    print("first pass: " + ", ".join(f"{k} {n}" for k, n in sorted(first_pass.items())))
    print("second pass: " + ", ".join(f"{k} {n}" for k, n in sorted(second.items())))
    print(f"refused checkpoints deleted and trained again: {len(refused)}")
    print(f"runs complete: {done}; lost: {expected - done}")
    print(
        "killed or written-beside jobs equal to a clean run of the same job (every metric but the times, the loss "
        "curve, every TensorBoard point): "
        f"{exact}/{checked}"
    )
    print(f"took {time.time() - started:.0f} s")
    if args.out is None:
        shutil.rmtree(root)
    badly = sum(n for k, n in [*first_pass.items(), *second.items()] if "badly" in k or "admitted" in k)
    sys.exit(0 if done == expected and exact == checked and not badly else 1)


if __name__ == "__main__":
    main()
