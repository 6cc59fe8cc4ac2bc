# @package _global_
# python -m pipeline +experiment=optimize : PSO of the monoped's virtual leg compliance for
# robustness (paper Section V-C): fitness = Q_V hypervolume on the 20^4 grid, every
# evaluation a cached transition store, the swarm checkpointed after every iteration. Then the
# baseline, the paper's optimum and ours side by side (fig:monokernel, resolution study), the
# linear-spring control experiment and fig:pso.
defaults:
  - override /model: monoped

grid: 20
pso:
  enabled: true
resolution:
  grids: [8, 12, 16, 20]

hydra:  # its own run directory (not the main model's)
  run:
    dir: outputs/runs/optimize/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
