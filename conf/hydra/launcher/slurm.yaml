# Slurm launcher (hydra-submitit-launcher): each job of a `-m` sweep is one task of one Slurm job array.
#   python -m dqn_patrol.train -m hydra/launcher=slurm variant=dqn,mu05,mu1e6,changeable seed=0,1,2
#   make table2 LAUNCHER=slurm SEEDS=2
# As it is, it runs on the single-node cluster of cluster/slurm/up.sh (partition `local`; SLURM_CONF must name
# that cluster's slurm.conf, which experiments/table2.sh sets for LAUNCHER=slurm). On a site cluster set
# partition, account, timeout_min and mem_gb below, or on the command line (hydra.launcher.partition=cpu).
# It extends the plugin's `submitit_slurm` (hydra_plugins/hydra_submitit_launcher/config.py, SlurmQueueConf):
# every key of that schema can be set here. The job runs the Python that submitted it (sys.executable, so this
# repository's .venv); on a site cluster that path must exist on the compute nodes (a shared file system).
defaults:
  - submitit_slurm
  - _self_

partition: local  # SITE: your cluster's partition (`sinfo -s` lists them)
# One training run (or one batched group, train.num_seeds) is one task: a tiny network on the CPU, one thread.
cpus_per_task: 1
mem_gb: 2  # SITE: a run needs well under 1 GB (torch and the replay memory)
# The job's time limit. A Table 2 run takes seconds to a few minutes, a 10-seed batched group under a minute
# here. SITE: raise it for bigger budgets (train.max_env_steps) or slow nodes.
timeout_min: 10
array_parallelism: 64  # tasks of the array running at once
# A job that reaches timeout_min is not requeued (max_num_timeout: 0): Slurm stops it (SIGTERM, SIGKILL 30 s
# later), it ends TIMEOUT and the sweep reports it; rerunning the same sweep resumes it from its checkpoint
# (python -m dqn_patrol.train resumes a run dir that holds checkpoint.pt). At a time limit Slurm sends the task
# SIGTERM twice, a few ms apart (to the job step, then to the job), which the trainer takes as one request, as it
# does scancel's one: it saves at the next env step and stops.
max_num_timeout: 0
# Slurm extras with no key of their own, passed to sbatch as --KEY=VALUE.
#   SITE: account: my_account, qos: normal, or anything else sbatch takes (constraint, mail-type, ...)
additional_parameters:
  # submitit always asks Slurm for SIGUSR2 signal_delay_s (120 s) before the time limit, and with
  # max_num_timeout 0 its handler then raises an error inside the trainer: training stops there and the job
  # ends COMPLETED, a timeout shown as "Job not requeued because: timed-out too many times". SIGURG instead
  # (which Python ignores) lets the job run to its limit and end TIMEOUT, as Slurm reports it.
  signal: URG@60
# Commands run in the sbatch script before the job. SITE: e.g. - module load python/3.11
setup: []
