# The primary config: the typed schema (dqn_patrol/config.py), the variant, then this file's overrides.
# Every key is documented in the schema; `python -m dqn_patrol.train --cfg job` prints the resolved config.
defaults:
  - base_config
  - variant: changeable
  - algo: dqn
  - ablation: null  # conf/ablation/: Rainbow without one of its parts (with algo=rainbow)
  - zoo: null  # conf/zoo/: a Gymnasium env with RL Zoo's tuned DQN settings (after algo: its values win)
  - override hydra/job_logging: patrol
  - _self_

hydra:
  run:
    # A fixed dir per command (no timestamp), so the same command continues an interrupted run:
    # outputs/<variant or constant mu>/<the other overrides, if any>/seed<seed>
    dir: outputs/${patrol_name:${variant.name},${mu},${env.id}}/${patrol_subdir:${hydra.job.override_dirname}}seed${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${patrol_name:${variant.name},${mu},${env.id}}/${patrol_subdir:${hydra.job.override_dirname}}seed${seed}
  job:
    chdir: false
    config:
      override_dirname:
        # named by the first and last parts of the dir; how a run is shown or saved does not change it
        exclude_keys: [variant, mu, seed, env.id, train.progress, train.checkpoint_every, train.checkpoint_every_s]
