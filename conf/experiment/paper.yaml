# @package _global_
# python -m pipeline +experiment=paper : SLIP and NSLIP on the paper's 800 x 800 grid, side by
# side (fig:rummelT with SLIP's Q_V, fig:robustNoiseLevels, fig:setsize), the NSLIP energy
# sweep at eta = 7.5 deg (fig:stepdown), the SLIP bifurcation diagram, and a report beside the
# published values (paper §III-C, §IV-B, §IV-C).
defaults:
  - /model@compare.models.slip: slip
  - /model@compare.models.nslip: nslip
  - override /model: nslip

grid: 800
sweep:
  enabled: true

hydra:  # its own run directory (not the main model's)
  run:
    dir: outputs/runs/paper/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
