# Shared by up.sh and down.sh (sourced, not run): where the cluster lives and how its daemons are found.
# shellcheck shell=bash

SLURM_DIR="${SLURM_DIR:-/tmp/dqn_patrol_slurm}"
SLURM_DIR="$(realpath -m "$SLURM_DIR")"  # absolute: it is written into slurm.conf
export SLURM_CONF="$SLURM_DIR/etc/slurm.conf"  # every Slurm command below reads this cluster's config
# The daemons in the order up.sh starts them (down.sh stops them in reverse), each with its pid file.
# shellcheck disable=SC2034  # used by up.sh and down.sh
DAEMONS=(munged mariadbd slurmdbd slurmctld slurmd)

say() { echo "slurm: $*" >&2; }
die() {
    echo "slurm: error: $*" >&2
    exit 1
}

pid_file() { echo "$SLURM_DIR/run/$1.pid"; }

# The pid of daemon $1 if its pid file names a live process of that name (a stale file, a pid reused by another
# program, or a daemon that died and is a zombie until init reaps it, gives nothing).
daemon_pid() {
    local file pid
    file="$(pid_file "$1")"
    [[ -s "$file" ]] || return 1
    pid="$(tr -dc 0-9 <"$file")"
    [[ -n "$pid" && "$(cat "/proc/$pid/comm" 2>/dev/null)" == "$1" ]] || return 1
    [[ "$(awk '{print $3}' "/proc/$pid/stat" 2>/dev/null)" != Z ]] || return 1
    echo "$pid"
}

running() { daemon_pid "$1" >/dev/null; }

# shellcheck source=cluster/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/../common.sh"
