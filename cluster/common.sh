# Shared by cluster/slurm and cluster/ray (sourced, not run).
# shellcheck shell=bash

# Wait up to $1 s for the command after it to succeed (polling every half second).
wait_for() {
    local deadline=$((SECONDS + $1))
    shift
    until "$@" >/dev/null 2>&1; do
        ((SECONDS < deadline)) || return 1
        sleep 0.5
    done
}
