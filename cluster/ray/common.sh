# Shared by up.sh and down.sh (sourced, not run): the cluster's environment and how its processes are found.
# shellcheck shell=bash

# shellcheck source=cluster/ray/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
PYTHON="${PYTHON:-.venv/bin/python}"  # relative to the repository root, where up.sh and down.sh run
# The processes that `ray start` leaves running carry this variable (up.sh gives it to `ray start`): they and
# their descendants (the raylet's agents and workers) are the cluster, which down.sh stops, and no other Ray
# process of the machine.
MARK="DQN_PATROL_RAY_CLUSTER=$DQN_PATROL_RAY_DIR"

say() { echo "ray: $*" >&2; }
die() {
    echo "ray: error: $*" >&2
    exit 1
}

# The pids of the cluster's live processes, one a line: those whose environment holds MARK, and their descendants
# (the agents and workers that the raylet starts inherit MARK, but retitle themselves with setproctitle, which can
# overwrite what /proc/PID/environ shows).
cluster_pids() {
    local dir pid ppid table found=" " more=1
    for dir in /proc/[0-9]*; do
        pid="${dir#/proc/}"
        { tr '\0' '\n' <"$dir/environ"; } 2>/dev/null | grep -qxF "$MARK" && found+="$pid "
    done
    table="$(ps -e -o pid= -o ppid= -o stat=)"
    while ((more)); do
        more=0
        while read -r pid ppid _; do
            if [[ $found == *" $ppid "* && $found != *" $pid "* ]]; then
                found+="$pid "
                more=1
            fi
        done <<<"$table"
    done
    # Not the zombies: they are gone but for their exit status, which their parent has not collected yet.
    while read -r pid ppid stat; do
        [[ $found == *" $pid "* && $stat != Z* && $pid != "$$" && $pid != "$BASHPID" ]] && echo "$pid"
    done <<<"$table"
    return 0
}

# Whether anything accepts connections on the head node's port (at once, where `ray status` would wait).
listening() { timeout 2 bash -c ": </dev/tcp/127.0.0.1/$DQN_PATROL_RAY_PORT" 2>/dev/null; }

# `ray status` against the cluster, bounded: a client that cannot reach the head node retries for minutes.
cluster_status() { timeout 20 "$PYTHON" -m ray.scripts.scripts status --address "$DQN_PATROL_RAY_ADDRESS"; }

# Whether the head node is up and its node's CPUs are registered (`ray status` exits 0 before that too, saying
# "No cluster status").
cluster_ready() {
    local out
    listening || return 1
    out="$(cluster_status 2>/dev/null)" || return 1
    grep -q '^Active:' <<<"$out" && grep -Eq '^ *[0-9.]+/[0-9.]+ CPU' <<<"$out"
}

# The TCP and UDP sockets that the cluster's processes listen on beyond the loopback, one "address process" a line.
outward_listeners() {
    local pids line
    pids=" $(cluster_pids | tr '\n' ' ') "
    ss -H -l -t -u -n -p 2>/dev/null | while read -r line; do
        local local_addr pid
        local_addr="$(awk '{print $5}' <<<"$line")"
        case "$local_addr" in 127.* | \[::1\]:* | \[::ffff:127.*) continue ;; esac
        for pid in $(grep -o 'pid=[0-9]*' <<<"$line" | tr -dc '0-9\n'); do
            if [[ $pids == *" $pid "* ]]; then
                echo "$local_addr $(cat "/proc/$pid/comm" 2>/dev/null) (pid $pid)"
                break
            fi
        done
    done
}

# shellcheck source=cluster/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/../common.sh"
