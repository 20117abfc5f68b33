"""``python cluster/slurm/sweep_jobs.py SWEEP [--wait]``: the Slurm jobs of a Hydra sweep and their states.

hydra-submitit-launcher stops waiting at the first job that failed (its error names that job's Slurm state) and
leaves the others running. This lists every job dir of the sweep with the Slurm job that last ran it and its
state from ``sacct`` (COMPLETED, CANCELLED, TIMEOUT, FAILED, OUT_OF_MEMORY, ...), then the jobs that never got
to start one (cancelled while pending). ``--wait`` first waits until none of them is pending or running, so that
what is aggregated next is final. Job ids come from the sweep's ``.submitit/<id>`` dirs, the job dir of an id from
``.hydra/hydra.yaml`` (``hydra.job.id``, written when the job starts). The list also goes to
``SWEEP/slurm_jobs.tsv`` (job dir, Slurm id, state), where the Table 2 report finds each failed job's state. Exit
status 0 when every job dir's last job COMPLETED, 1 otherwise, 2 when ``sacct`` does not answer.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import yaml

ID = re.compile(r"^(\d+)(?:_(\d+))?$")  # a job (12) or an array task (12_3), as submitit names its dirs
UNFINISHED = {"PENDING", "RUNNING", "REQUEUED", "RESIZING", "SUSPENDED", "COMPLETING", "CONFIGURING", "REQUEUE_HOLD"}


def _key(job_id: str) -> tuple[int, int]:
    main, task = ID.match(job_id).groups()  # type: ignore[union-attr]
    return int(main), int(task or -1)


def submitted_ids(sweep: Path) -> tuple[list[str], list[str]]:
    """The Slurm ids submitit made a folder for under ``sweep``: all of them, and those of the last launch.

    Each multirun launch is one job array, with its folders in ``<sweep dir>/.submitit/``; the array with the
    highest id there is the last launch, the others are earlier attempts (a rerun of the sweep supersedes them).
    """
    every, last = [], []
    for folder in sorted(sweep.glob("**/.submitit")):
        names = {d.name for d in folder.iterdir() if d.is_dir() and ID.match(d.name)}
        arrays = {n.split("_")[0] for n in names if "_" in n}
        ids = sorted((n for n in names if n not in arrays), key=_key)  # 12/ holds only the array's sbatch script
        every += ids
        if ids:
            newest = _key(ids[-1])[0]
            last += [i for i in ids if _key(i)[0] == newest]
    return sorted(every, key=_key), sorted(last, key=_key)


def job_dirs(sweep: Path) -> dict[Path, str]:
    """Hydra job dir -> the Slurm id that last ran it (hydra.job.id)."""
    found: dict[Path, str] = {}
    for hydra_yaml in sorted(sweep.glob("**/.hydra/hydra.yaml")):
        try:
            job_id = str(yaml.safe_load(hydra_yaml.read_text())["hydra"]["job"]["id"])
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            continue
        if ID.match(job_id):
            found[hydra_yaml.parent.parent] = job_id
    return found


def sacct(ids: list[str]) -> dict[str, dict[str, str]]:
    """id -> {State, Elapsed, ExitCode}; the tasks of an array still pending are listed one by one."""
    if not ids:
        return {}
    arrays = sorted({i.split("_")[0] for i in ids}, key=int)
    out = subprocess.run(
        ["sacct", "-X", "-n", "-P", "-o", "JobID,State,Elapsed,ExitCode", "-j", ",".join(arrays)],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    states: dict[str, dict[str, str]] = {}
    for line in out.splitlines():
        job_id, state, elapsed, exit_code = line.split("|")
        row = {"State": state.split()[0], "Elapsed": elapsed, "ExitCode": exit_code}  # "CANCELLED by 0"
        pending = re.match(r"^(\d+)_\[([\d,\-]+)(?:%\d+)?\]$", job_id)  # 12_[2-3%64]: tasks not started yet
        if pending:
            for part in pending.group(2).split(","):
                lo, _, hi = part.partition("-")
                for k in range(int(lo), int(hi or lo) + 1):
                    states[f"{pending.group(1)}_{k}"] = row
        else:
            states[job_id] = row
    return states


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--wait", action="store_true", help="wait until no job is pending or running")
    parser.add_argument("--timeout", type=float, default=None, help="with --wait: give up after this many seconds")
    args = parser.parse_args(argv)
    ids, last = submitted_ids(args.sweep)
    if not ids:
        print(f"no Slurm jobs under {args.sweep} (no .submitit/<id> dirs)")
        return 0
    try:
        states = sacct(ids)
        told = False
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        while args.wait and (busy := [i for i in ids if states.get(i, {}).get("State") in UNFINISHED]):
            if deadline is not None and time.monotonic() > deadline:
                print(f"gave up waiting after {args.timeout:g} s for {' '.join(busy)}", flush=True)
                break
            if not told:
                print(f"waiting for {len(busy)} Slurm jobs still pending or running: {' '.join(busy)}", flush=True)
                told = True
            time.sleep(2)
            states = sacct(ids)
    except (OSError, subprocess.SubprocessError) as err:
        detail = getattr(err, "stderr", "") or err
        print(f"error: sacct did not answer (SLURM_CONF={os.environ.get('SLURM_CONF')}): {detail}", file=sys.stderr)
        return 2
    dirs = job_dirs(args.sweep)
    ok = True
    table = ["job_dir\tslurm_job\tstate"]
    print(f"Slurm jobs of {args.sweep} (the last one of each job dir):")
    for job_dir, job_id in dirs.items():
        row = states.get(job_id, {"State": "UNKNOWN", "Elapsed": "?", "ExitCode": "?"})
        ok &= row["State"] == "COMPLETED"
        rel = job_dir.relative_to(args.sweep) if job_dir.is_relative_to(args.sweep) else job_dir
        print(f"  {rel!s:<28} job {job_id:<8} {row['State']:<13} {row['Elapsed']}  exit {row['ExitCode']}")
        table.append(f"{rel}\t{job_id}\t{row['State']}")
    tmp = args.sweep / "slurm_jobs.tsv.tmp"
    tmp.write_text("\n".join(table) + "\n")
    tmp.replace(args.sweep / "slurm_jobs.tsv")  # whole or not at all
    for job_id in (i for i in last if i not in set(dirs.values())):  # of the last launch, it never started a job
        row = states.get(job_id, {"State": "UNKNOWN"})
        ok &= row["State"] == "COMPLETED"
        print(f"  {'(never started a job dir)':<28} job {job_id:<8} {row['State']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
