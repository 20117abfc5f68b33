#!/usr/bin/env bash
# Bring up a real single-node Slurm cluster on this machine, for Hydra sweeps through hydra-submitit-launcher:
#
#   sudo bash cluster/slurm/up.sh          # then: export SLURM_CONF=/tmp/dqn_patrol_slurm/etc/slurm.conf
#   make table2 LAUNCHER=slurm SEEDS=2     # (experiments/table2.sh sets SLURM_CONF itself for LAUNCHER=slurm)
#   bash cluster/slurm/down.sh             # stop it again
#
# Slurm 22.05 and munge from Debian's packages (installed with apt where missing), plus slurmdbd on a private
# MariaDB: submitit learns a job's state from `sacct`, which needs accounting storage; without it a job that
# was cancelled or timed out would be waited on forever. One controller and one node (localhost, 127.0.0.1,
# every CPU of `nproc`), partition `local`.
#
# Everything lives in one dir, SLURM_DIR [/tmp/dqn_patrol_slurm]: etc/ (slurm.conf, slurmdbd.conf, munge.key),
# run/ (pid files, sockets), log/, state/, spool/, mariadb/. Nothing is written to /etc: commands find the
# cluster through SLURM_CONF. Idempotent: daemons already running are left as they are, the others started.
# Environment: SLURM_DIR, UP_TIMEOUT_S [60] (how long to wait for each daemon and for the node to be idle).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
HERE="$PWD"
# shellcheck source=SCRIPTDIR/common.sh
source ./common.sh
export PATH="$PATH:/usr/sbin:/sbin"
UP_TIMEOUT_S="${UP_TIMEOUT_S:-60}"

[[ $EUID -eq 0 ]] || die "up.sh must run as root: it installs packages with apt and runs the Slurm daemons as
root (try: sudo bash cluster/slurm/up.sh)"

# ---- packages: install only what is missing -----------------------------------------------------------------
# command -> the Debian package that provides it (slurm-wlm pulls slurmctld, slurmd and slurm-client)
declare -A PROVIDER=(
    [munged]=munge [slurmctld]=slurm-wlm [slurmd]=slurm-wlm [sinfo]=slurm-wlm [sacct]=slurm-wlm
    [slurmdbd]=slurmdbd [mariadbd]=mariadb-server [mariadb-install-db]=mariadb-server [mariadb]=mariadb-client
)
missing=()
for cmd in "${!PROVIDER[@]}"; do
    command -v "$cmd" >/dev/null || missing+=("${PROVIDER[$cmd]}")
done
if ((${#missing[@]})); then
    mapfile -t missing < <(printf '%s\n' "${missing[@]}" | sort -u)
    command -v apt-get >/dev/null || die "missing ${missing[*]} and no apt-get here to install them (a Debian or
Ubuntu machine is needed, or install Slurm 22.05+, munge, slurmdbd and MariaDB yourself)"
    say "installing ${missing[*]} with apt-get"
    # Keep the packages' maintainer scripts from starting system-wide munge/mariadb/slurm services: this
    # cluster runs its own daemons. policy-rc.d exiting 101 is Debian's switch for that (invoke-rc.d honours it).
    policy=/usr/sbin/policy-rc.d
    if [[ ! -e $policy ]]; then
        printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod 755 "$policy"
        trap 'rm -f "$policy"' EXIT
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q || die "apt-get update failed (no network to the Debian mirrors?)"
    apt-get install -y -q --no-install-recommends "${missing[@]}" || die "apt-get install ${missing[*]} failed"
    for cmd in "${!PROVIDER[@]}"; do
        command -v "$cmd" >/dev/null || die "$cmd is still missing after installing ${PROVIDER[$cmd]}"
    done
fi

# ---- the cluster's dir and config --------------------------------------------------------------------------
mkdir -p "$SLURM_DIR"/{etc,run,log,state/slurmctld,state/munge,spool/slurmd}
chmod 700 "$SLURM_DIR/state/munge"  # munged refuses a seed others can read (the key is 400, below)
chmod 755 "$SLURM_DIR" "$SLURM_DIR/etc" "$SLURM_DIR/run"  # slurm.conf and the munge socket are for every user
if [[ ! -s "$SLURM_DIR/etc/munge.key" ]]; then
    dd if=/dev/urandom of="$SLURM_DIR/etc/munge.key" bs=1024 count=1 status=none
fi
chmod 400 "$SLURM_DIR/etc/munge.key"
pass_file="$SLURM_DIR/etc/storage_pass"  # the MariaDB password of slurmdbd, made once with the database
[[ -s "$pass_file" ]] || (umask 077 && od -An -N12 -tx1 /dev/urandom | tr -d ' \n' >"$pass_file")

cpus="$(nproc)"
# RealMemory 90% of MemTotal: slurmd drains a node whose configured memory exceeds what it finds.
memory_mb="$(awk '/^MemTotal:/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)"
render() {  # template $1 -> file $2, written only when it changes (the daemons keep what they read)
    local tmp
    tmp="$(mktemp "$2.XXXXXX")"
    sed -e "s|@SLURM_DIR@|$SLURM_DIR|g" -e "s|@CPUS@|$cpus|g" -e "s|@MEMORY_MB@|$memory_mb|g" \
        -e "s|@STORAGE_PASS@|$(cat "$pass_file")|g" "$1" >"$tmp"
    chmod 600 "$tmp"
    if [[ -f "$2" ]] && cmp -s "$tmp" "$2"; then
        rm -f "$tmp"
        return
    fi
    for d in "${DAEMONS[@]}"; do
        if running "$d"; then
            rm -f "$tmp"
            say "warning: $1 has changed but $d is running with the old $2: run down.sh, then up.sh, to apply it"
            return
        fi
    done
    mv "$tmp" "$2"
}
render "$HERE/slurm.conf.in" "$SLURM_CONF"
chmod 644 "$SLURM_CONF"  # read by every Slurm command, as any user
render "$HERE/slurmdbd.conf.in" "$SLURM_DIR/etc/slurmdbd.conf"  # 600: slurmdbd refuses anything else

logs="see the logs in $SLURM_DIR/log/"
start_failed() { die "$1 did not start within ${UP_TIMEOUT_S}s; $logs ($(tail -n 5 "$SLURM_DIR/log/$1.log" 2>/dev/null |
    tr '\n' ' '))"; }

# ---- munged: authentication of every Slurm message --------------------------------------------------------
munge_socket="$SLURM_DIR/run/munge.socket"
if ! running munged; then
    say "starting munged"
    munged --key-file="$SLURM_DIR/etc/munge.key" --socket="$munge_socket" --pid-file="$(pid_file munged)" \
        --log-file="$SLURM_DIR/log/munged.log" --seed-file="$SLURM_DIR/state/munge/munged.seed" ||
        start_failed munged
fi
munge_ok() { munge -n -S "$munge_socket" | unmunge -S "$munge_socket"; }
wait_for "$UP_TIMEOUT_S" munge_ok || start_failed munged

# ---- MariaDB: the accounting database behind slurmdbd (and so behind sacct) --------------------------------
db_socket="$SLURM_DIR/run/mariadb.socket"
if [[ ! -d "$SLURM_DIR/mariadb/mysql" ]]; then
    say "creating the accounting database in $SLURM_DIR/mariadb"
    mariadb-install-db --no-defaults --datadir="$SLURM_DIR/mariadb" --user=root --skip-test-db \
        --auth-root-authentication-method=socket >"$SLURM_DIR/log/mariadb-install.log" 2>&1 ||
        die "mariadb-install-db failed; see $SLURM_DIR/log/mariadb-install.log"
fi
if ! running mariadbd; then
    say "starting mariadbd"
    # --no-defaults: none of the system's /etc/mysql config; a small buffer pool, TCP on 127.0.0.1 only.
    setsid mariadbd --no-defaults --datadir="$SLURM_DIR/mariadb" --socket="$db_socket" \
        --pid-file="$(pid_file mariadbd)" --log-error="$SLURM_DIR/log/mariadbd.log" --user=root \
        --bind-address=127.0.0.1 --port=16806 --skip-name-resolve --innodb-buffer-pool-size=64M \
        </dev/null >>"$SLURM_DIR/log/mariadbd.log" 2>&1 &
fi
wait_for "$UP_TIMEOUT_S" mariadb-admin --no-defaults --socket="$db_socket" -u root ping || start_failed mariadbd
wait_for 10 running mariadbd || start_failed mariadbd
# The database user of slurmdbd (idempotent: sets the password again, grants again).
mariadb --no-defaults --socket="$db_socket" -u root <<SQL || die "could not create the database user; $logs"
CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1';
ALTER USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$(cat "$pass_file")';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';
SQL

# ---- slurmdbd, then the cluster in its database -------------------------------------------------------------
if ! running slurmdbd; then
    say "starting slurmdbd"
    slurmdbd || start_failed slurmdbd  # finds slurmdbd.conf beside $SLURM_CONF
fi
wait_for "$UP_TIMEOUT_S" sacctmgr -n list cluster || start_failed slurmdbd
if [[ -z "$(sacctmgr -n -P list cluster dqnpatrol format=cluster)" ]]; then
    sacctmgr -i add cluster dqnpatrol >/dev/null || die "sacctmgr add cluster dqnpatrol failed; $logs"
fi

# ---- slurmctld and slurmd -----------------------------------------------------------------------------------
if ! running slurmctld; then
    say "starting slurmctld"
    slurmctld || start_failed slurmctld
fi
ctld_up() { [[ "$(scontrol ping)" == *UP* ]]; }
wait_for "$UP_TIMEOUT_S" ctld_up || start_failed slurmctld
if ! running slurmd; then
    say "starting slurmd (node localhost, $cpus CPUs, ${memory_mb} MB)"
    slurmd -N localhost || start_failed slurmd  # -N: the node name of slurm.conf, whatever the hostname
fi
node_idle() { [[ "$(sinfo -h -n localhost -o %T)" == idle ]]; }
if ! wait_for "$UP_TIMEOUT_S" node_idle; then
    state="$(sinfo -h -n localhost -o '%T %E' 2>&1 || true)"
    die "node localhost is not idle after ${UP_TIMEOUT_S}s (sinfo: ${state:-nothing}); $logs (slurmd.log, slurmctld.log)"
fi

# ---- how to use it -----------------------------------------------------------------------------------------
sinfo >&2
cat >&2 <<EOF
slurm: up: cluster dqnpatrol, node localhost ($cpus CPUs), partition local; state and logs in $SLURM_DIR
Use it (sinfo, squeue, sacct, scancel all read SLURM_CONF):
  export SLURM_CONF=$SLURM_CONF
  make table2 LAUNCHER=slurm SEEDS=2 SWEEP=multirun/table2_slurm   # table2.sh sets SLURM_CONF for LAUNCHER=slurm
  .venv/bin/python -m dqn_patrol.train -m hydra/launcher=slurm variant=dqn,mu05 seed=0,1
  squeue; sacct -X -o JobID,JobName,State,Elapsed
Stop it: bash cluster/slurm/down.sh
EOF
