# An example Slurm launcher for the Table 2 sweep (hydra-submitit-launcher): copy it, set your partition.
#   python -m dqn_patrol.train -m hydra/launcher=slurm_example variant=dqn,mu05,mu1e6,changeable seed=0,1,2
# It extends the plugin's `submitit_slurm` (hydra_plugins/hydra_submitit_launcher/config.py, SlurmQueueConf):
# every key of that schema can be overridden here or on the command line (hydra.launcher.partition=gpu).
# One training run is one Slurm task: a tiny network on the CPU, one thread (the trainer sets it), well under 1 GB.
defaults:
  - submitit_slurm
  - _self_

partition: cpu  # CHANGE ME: your cluster's partition (`sinfo -s` lists them)
timeout_min: 30  # one default run takes seconds to a few minutes; mu = 0.5 runs to its budget
cpus_per_task: 1
mem_gb: 2
array_parallelism: 64  # jobs of the array running at once
# A job killed at timeout_min is requeued up to this many times; with train.checkpoint_every=N on the command
# line it resumes from its last checkpoint (python -m dqn_patrol.train resumes a run dir by itself).
max_num_timeout: 0
# Slurm extras with no key of their own, passed to sbatch as --KEY=VALUE:
additional_parameters: {}
# Commands run in the sbatch script before the job, e.g. activating this repository's virtualenv:
setup:
  - source .venv/bin/activate
