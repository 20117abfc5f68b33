# The primary config: the typed schema (dqn_patrol/config.py), the variant, then this file's overrides.
# Every key is documented in the schema; `python -m dqn_patrol.train --cfg job` prints the resolved config.
defaults:
  - base_config
  - variant: changeable
  - algo: dqn
  - _self_

hydra:
  run:
    dir: outputs/${variant.name}/seed${seed}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${variant.name}/seed${seed}/${hydra.job.num}
  job:
    chdir: false
