#!/usr/bin/env bash
# Start a real single-node Ray cluster on this machine, for Hydra sweeps through hydra-ray-launcher:
#
#   make ray-up                                     # or: bash cluster/ray/up.sh (the `ray` extra installed)
#   source cluster/ray/env.sh                       # every shell that runs a sweep on it needs its environment
#   .venv/bin/python -m dqn_patrol.train -m hydra/launcher=ray_cluster variant=dqn,mu05 seed=0 train.num_seeds=2
#   SEEDS=2 LAUNCHER=ray_cluster bash experiments/table2.sh
#   make ray-down                                   # or: bash cluster/ray/down.sh
#
# One head node, bound to 127.0.0.1 (its GCS on DQN_PATROL_RAY_PORT [6390]; every server of it listens on the
# loopback only, which up.sh checks), no dashboard, token authentication, no usage stats, DQN_PATROL_RAY_CPUS
# [nproc] CPUs. Everything it writes is in DQN_PATROL_RAY_DIR [/tmp/dqn_patrol_ray]: the token, the sessions' logs
# and spilled objects. Its workers run PYTHON [.venv/bin/python]: the sweep's Python must be the same (the same
# Ray and cloudpickle), and their working dir is the repository root, so a relative hydra.sweep.dir (multirun/...)
# lands where it would with any other launcher when the sweep is started from the root (as the Makefile and
# experiments/table2.sh do). Idempotent: a cluster already up is left as it is.
# Environment: the above, DQN_PATROL_RAY_OBJECT_STORE_BYTES [256 MiB], UP_TIMEOUT_S [60] (how long to wait for
# `ray status` to show the node).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."  # the repository root: the workers' working dir
# shellcheck source=cluster/ray/common.sh
source cluster/ray/common.sh
UP_TIMEOUT_S="${UP_TIMEOUT_S:-60}"
CPUS="${DQN_PATROL_RAY_CPUS:-$(nproc)}"
# A sweep passes only configs and results through the object store (kilobytes): keep it small on a shared machine.
OBJECT_STORE_BYTES="${DQN_PATROL_RAY_OBJECT_STORE_BYTES:-268435456}"

[[ -x "$PYTHON" ]] || die "no $PYTHON: run make install first, or set PYTHON"
"$PYTHON" -c 'import ray, hydra_plugins.hydra_ray_launcher' 2>/dev/null ||
    die "$PYTHON has no ray or hydra-ray-launcher: install the extra (make ray-up does: make install-ray)"
command -v ss >/dev/null || die "ss (iproute2) is needed to check where the cluster listens"

if [[ -n "$(cluster_pids)" ]]; then
    if cluster_ready; then
        say "already up at $DQN_PATROL_RAY_ADDRESS (state and logs in $DQN_PATROL_RAY_DIR)"
        exit 0
    fi
    die "processes of a cluster in $DQN_PATROL_RAY_DIR are running, but it does not answer at $DQN_PATROL_RAY_ADDRESS:
run cluster/ray/down.sh, then up.sh again"
fi

mkdir -p "$DQN_PATROL_RAY_DIR"
chmod 700 "$DQN_PATROL_RAY_DIR"
if [[ ! -s "$RAY_AUTH_TOKEN_PATH" ]]; then  # 256 bits, as `ray get-auth-token --generate` makes them
    (umask 077 && "$PYTHON" -c 'import secrets; print(secrets.token_hex(32), end="")' >"$RAY_AUTH_TOKEN_PATH")
fi
chmod 600 "$RAY_AUTH_TOKEN_PATH"

say "starting the head node at $DQN_PATROL_RAY_ADDRESS ($CPUS CPUs, workers: $PYTHON)"
log="$DQN_PATROL_RAY_DIR/up.log"
if ! env "$MARK" "$PYTHON" -m ray.scripts.scripts start --head --node-ip-address=127.0.0.1 \
    --port="$DQN_PATROL_RAY_PORT" --num-cpus="$CPUS" --object-store-memory="$OBJECT_STORE_BYTES" \
    --include-dashboard=false --disable-usage-stats --temp-dir="$DQN_PATROL_RAY_DIR" </dev/null >"$log" 2>&1; then
    tail -n 5 "$log" >&2
    bash cluster/ray/down.sh || true  # whatever it had started
    die "ray start failed; see $log"
fi
if ! wait_for "$UP_TIMEOUT_S" cluster_ready; then
    bash cluster/ray/down.sh || true
    die "the head node does not show in \`ray status\` within ${UP_TIMEOUT_S}s; see $log and
$DQN_PATROL_RAY_DIR/session_latest/logs/"
fi
outward="$(outward_listeners)"
if [[ -n "$outward" ]]; then
    bash cluster/ray/down.sh || true
    die "the cluster listened beyond the loopback, so it was stopped:
$outward"
fi

cluster_status >&2 || true
cat >&2 <<USAGE
ray: up: head node at $DQN_PATROL_RAY_ADDRESS ($CPUS CPUs, listening on 127.0.0.1 only), state and logs in
$DQN_PATROL_RAY_DIR
Use it (each shell that runs a sweep or a ray command on it needs the environment of env.sh):
  source cluster/ray/env.sh
  $PYTHON -m dqn_patrol.train -m hydra/launcher=ray_cluster variant=dqn,mu05 seed=0 train.num_seeds=2
  SEEDS=2 LAUNCHER=ray_cluster PYTHON=$PYTHON bash experiments/table2.sh
Stop it: bash cluster/ray/down.sh
USAGE
