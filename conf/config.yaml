# python -m pipeline [model=slip|nslip] [grid=N] [key=value ...]   (see README)
defaults:
  - config_schema
  - cluster: local
  - transition: default
  - robust: default
  - sweep: default
  - scan: default
  - stochastic: default
  - policy: default
  - figures: default
  - blocks: default
  - operating_point: default
  - resolution: default
  - switches: none
  - grid_split: none
  - pso: default
  - store: local
  - model: nslip     # after the stage groups: a model config may override their defaults
  - _self_

grid: 800          # points per axis unless grid_split or model.axes.<axis>.n sets it
force: false       # recompute every store, even complete ones
lookup: conservative  # successor lookup: conservative (sound) or nearest (other tools' rule)
progress: null     # progress bar: null = when stderr is a terminal and not under CI

hydra:
  run:
    dir: outputs/runs/${model.name}/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}  # its swept values, e.g. 0_grid=10
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [store.root, cluster.address, hydra.run.dir, hydra.sweep.dir]
