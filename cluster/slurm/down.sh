#!/usr/bin/env bash
# Stop the single-node Slurm cluster of up.sh: cancel its jobs, then stop exactly the daemons up.sh started,
# found by their pid files in SLURM_DIR [/tmp/dqn_patrol_slurm]/run, in reverse order. Keeps SLURM_DIR (logs,
# job accounting, the database) so that up.sh brings the same cluster back; `rm -rf` it to start afresh.
# Safe to run when nothing is up.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
# shellcheck source=SCRIPTDIR/common.sh
source ./common.sh
export PATH="$PATH:/usr/sbin:/sbin"
STOP_TIMEOUT_S="${STOP_TIMEOUT_S:-40}"
[[ $EUID -eq 0 ]] || die "down.sh must run as root, as up.sh did: the daemons run as root
(try: sudo bash cluster/slurm/down.sh)"

# Jobs first: slurmd does not take its jobs' processes (slurmstepd and the job itself) down with it, by design.
# scancel sends them SIGTERM, SIGKILL KillWait (30 s) later; wait for the controller to see them gone.
if running slurmctld && running slurmd; then
    jobs="$(squeue -h -o %A 2>/dev/null | sort -u | tr '\n' ' ')" || jobs=""  # a controller that does not answer
    if [[ -n "${jobs// /}" ]]; then
        say "cancelling jobs $jobs"
        # shellcheck disable=SC2086
        scancel $jobs || true
        no_jobs() { [[ -z "$(squeue -h -o %A)" ]]; }
        wait_for "$STOP_TIMEOUT_S" no_jobs || say "warning: jobs still listed after ${STOP_TIMEOUT_S}s: $(squeue -h)"
    fi
fi

# The job steps of this cluster that outlived their slurmd (there should be none): slurmstepd processes whose
# environment names this cluster's SLURM_CONF.
stray_steps() {
    local p
    for p in $(pgrep -x slurmstepd || true); do
        if [[ $'\n'"$(tr '\0' '\n' <"/proc/$p/environ" 2>/dev/null)"$'\n' == *$'\n'"SLURM_CONF=$SLURM_CONF"$'\n'* ]]; then
            echo "$p"
        fi
    done
}

stop() {  # SIGTERM to daemon $1, SIGKILL if it is still there after STOP_TIMEOUT_S
    local pid
    pid="$(daemon_pid "$1")" || {
        rm -f "$(pid_file "$1")"
        return 0
    }
    say "stopping $1 (pid $pid)"
    kill -TERM "$pid" 2>/dev/null || true
    exited() { [[ ! -d /proc/$pid || "$(awk '{print $3}' "/proc/$pid/stat" 2>/dev/null)" == Z ]]; }
    if ! wait_for "$STOP_TIMEOUT_S" exited; then
        say "warning: $1 (pid $pid) ignored SIGTERM for ${STOP_TIMEOUT_S}s: SIGKILL"
        kill -KILL "$pid" 2>/dev/null || true
    fi
    # An exited daemon is a zombie until init reaps it (it lists in pgrep until then): wait for that too.
    reaped() { [[ ! -d /proc/$pid ]]; }
    wait_for 10 reaped || say "warning: $1 (pid $pid) has exited but is not reaped yet"
    rm -f "$(pid_file "$1")"
}

for ((i = ${#DAEMONS[@]} - 1; i >= 0; i--)); do
    stop "${DAEMONS[i]}"
done
tree() {  # pid $1 and all its descendants (a job step's tasks are children of its slurmstepd)
    local child
    echo "$1"
    for child in $(pgrep -P "$1" || true); do tree "$child"; done
}
strays="$(for p in $(stray_steps); do tree "$p"; done | tr '\n' ' ')"
if [[ -n "${strays// /}" ]]; then
    say "killing job steps left behind by slurmd, with their tasks: $strays"
    # shellcheck disable=SC2086
    kill -KILL $strays 2>/dev/null || true
    all_reaped() {
        local p
        for p in $strays; do [[ ! -d /proc/$p ]] || return 1; done
    }
    wait_for 10 all_reaped || say "warning: not reaped yet: $strays"
fi
say "down (state and logs kept in $SLURM_DIR)"
