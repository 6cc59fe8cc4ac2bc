# python -m pipeline [model=slip|nslip] [grid=N] [key=value ...]   (see README)
defaults:
  - config_schema
  - cluster: local
  - transition: default
  - robust: default
  - sweep: default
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
progress: null     # progress bar: null = when stderr is a terminal and not under CI

hydra:
  run:
    dir: outputs/runs/${model.name}/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${model.name}_grid${grid}
  job:
    chdir: false
  help:
    app_name: pipeline
    header: |-
      Viable sets of running models (Heim & Sprowitz, T-RO 2019) as a cached Dask + Zarr pipeline.
      Stages: transition map (Dask fan-out into Zarr) -> viable sets -> figure -> report.
    footer: |-
      Examples:
        python -m pipeline model=nslip grid=800
        python -m pipeline -m model=slip,nslip grid=200
        python -m pipeline model=slip model.energy=2000 cluster.address=tcp://HOST:8786
      Keys: grid, force, progress, model.*, model.axes.<axis>.{lo,hi,n}, store.root,
      cluster.{address,n_workers,processes,dashboard_address}, transition.{chunk_points,tol}, figures.{dpi,pdf}.
      Print the composed config without running: --cfg job
    template: |-
      ${hydra.help.header}

      == Config groups ==
      $APP_CONFIG_GROUPS
      == Config ==
      $CONFIG
      ${hydra.help.footer}
