#!/usr/bin/env bash
# Stop the Ray cluster of up.sh: exactly its processes (those that carry its mark and their descendants, workers
# included, found in /proc), in the order `ray stop` uses (the raylet, then the others, the GCS last), SIGTERM
# and, after STOP_TIMEOUT_S [30], SIGKILL. Unlike `ray stop` it leaves any other Ray on the machine alone. Keeps
# DQN_PATROL_RAY_DIR (the token, the sessions' logs); `rm -rf` it to start afresh. Safe to run when nothing is up.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
# shellcheck source=cluster/ray/common.sh
source cluster/ray/common.sh
STOP_TIMEOUT_S="${STOP_TIMEOUT_S:-30}"

stop() {  # SIGTERM to the pids given, SIGKILL to those still there after STOP_TIMEOUT_S
    (($#)) || return 0
    kill -TERM "$@" 2>/dev/null || true
    exited() {  # gone, or a zombie
        local pid
        for pid in "$@"; do
            [[ ! -d /proc/$pid || "$(awk '{print $3}' "/proc/$pid/stat" 2>/dev/null)" == Z ]] || return 1
        done
    }
    if ! wait_for "$STOP_TIMEOUT_S" exited "$@"; then
        say "warning: still running ${STOP_TIMEOUT_S}s after SIGTERM: SIGKILL to $*"
        kill -KILL "$@" 2>/dev/null || true
        wait_for 10 exited "$@" || say "warning: still there after SIGKILL: $*"
    fi
    # An exited process is a zombie until its parent (init, for the daemons) reaps it: wait for that too.
    reaped() {
        local pid
        for pid in "$@"; do
            [[ ! -d /proc/$pid ]] || return 1
        done
    }
    wait_for 10 reaped "$@" || say "warning: exited but not reaped yet: $*"
}

mapfile -t pids < <(cluster_pids)
if ((${#pids[@]} == 0)); then
    say "nothing up (no process of a cluster in $DQN_PATROL_RAY_DIR)"
    exit 0
fi
say "stopping the cluster in $DQN_PATROL_RAY_DIR (${#pids[@]} processes)"
# Sorted out before any is stopped: the raylet's children, once orphaned, are no longer known as the cluster's.
raylets=() others=() gcs=()
for pid in "${pids[@]}"; do
    case "$(cat "/proc/$pid/comm" 2>/dev/null)" in
        raylet) raylets+=("$pid") ;;
        gcs_server) gcs+=("$pid") ;;
        *) others+=("$pid") ;;
    esac
done
stop "${raylets[@]}"
stop "${others[@]}"
stop "${gcs[@]}"
mapfile -t left < <(cluster_pids)
if ((${#left[@]})); then  # started while the others stopped (a worker), or still there after SIGKILL
    stop "${left[@]}"
fi
mapfile -t left < <(cluster_pids)
((${#left[@]} == 0)) || die "processes of the cluster are still running: ${left[*]}"
say "down (token and logs kept in $DQN_PATROL_RAY_DIR)"
