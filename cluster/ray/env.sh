# The environment of the local Ray cluster of cluster/ray/up.sh (sourced, not run): up.sh and down.sh read it, and
# so must every shell that runs a sweep on the cluster (hydra/launcher=ray_cluster):
#
#   source cluster/ray/env.sh
#   .venv/bin/python -m dqn_patrol.train -m hydra/launcher=ray_cluster variant=dqn,mu05 seed=0 train.num_seeds=2
#
#   DQN_PATROL_RAY_DIR [/tmp/dqn_patrol_ray]  the cluster's temp dir (sessions, logs, object spilling) and its token
#   DQN_PATROL_RAY_PORT [6390]                the head node's GCS port, on 127.0.0.1
# shellcheck shell=bash

DQN_PATROL_RAY_DIR="$(realpath -m "${DQN_PATROL_RAY_DIR:-/tmp/dqn_patrol_ray}")"  # ray start wants an absolute path
DQN_PATROL_RAY_PORT="${DQN_PATROL_RAY_PORT:-6390}"
export DQN_PATROL_RAY_DIR DQN_PATROL_RAY_PORT
# Where conf/hydra/launcher/ray_cluster.yaml connects (ray.init(address=...)).
export DQN_PATROL_RAY_ADDRESS="127.0.0.1:$DQN_PATROL_RAY_PORT"
# Ray on Linux replaces 127.0.0.1 by the machine's outward address, for the head node (whose servers then listen on
# every interface) and for a client alike (which then cannot reach a head node bound to 127.0.0.1). This switch,
# made for single-machine Ray on macOS and Windows, keeps both on 127.0.0.1: nothing listens beyond the loopback.
export RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0
# Ray's token authentication (on by default): the head node and every client read the token from this file,
# which up.sh creates (mode 600).
export RAY_AUTH_TOKEN_PATH="$DQN_PATROL_RAY_DIR/auth_token"
export RAY_USAGE_STATS_ENABLED=0  # no usage reports (there is no network to send them to anyway)
