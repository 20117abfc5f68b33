# Ray launcher (hydra-ray-launcher's `ray`, the `ray` extra): each job of a `-m` sweep is one Ray task on a running
# Ray cluster, by default the single-node one of cluster/ray/up.sh (127.0.0.1:6390):
#   make ray-up && source cluster/ray/env.sh
#   .venv/bin/python -m dqn_patrol.train -m hydra/launcher=ray_cluster variant=dqn,mu05 seed=0 train.num_seeds=2
#   SEEDS=2 LAUNCHER=ray_cluster bash experiments/table2.sh
# The shell needs env.sh's environment (the token, and RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, without which Ray turns
# 127.0.0.1 into the machine's outward address and never reaches the head node). With no cluster there, ray.init
# retries for about 12 minutes before it fails.
# Jobs run in the workers' working dir, the repository root for up.sh's cluster: a relative hydra.sweep.dir lands
# where it would with any other launcher only for a sweep started from the root.
# It extends the plugin's `ray` (hydra_plugins/hydra_ray_launcher/_config.py, RayLauncherConf): `init` is passed to
# ray.init, `remote` to ray.remote for every job; e.g. hydra.launcher.ray.init.address=HOST:PORT for another cluster.
defaults:
  - ray
  - _self_

ray:
  init:
    address: ${oc.env:DQN_PATROL_RAY_ADDRESS,127.0.0.1:6390}  # the head node's GCS; env.sh sets the variable
    # The plugin sets object_store_memory (75 MiB) when the key is absent, and ray.init refuses any value when it
    # connects to an existing cluster ("When connecting to an existing cluster, object_store_memory must not be
    # provided"): null keeps it out.
    object_store_memory: null
  remote:
    # One job is one process on one core (the trainer sets torch to one thread), a batched group of
    # train.num_seeds seeds included: as many jobs at once as the cluster has CPUs.
    num_cpus: 1
