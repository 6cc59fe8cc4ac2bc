# @package _global_
# python -m pipeline +experiment=monoped_paper : the monoped's baseline [8, 0, 0, 0]e3 and the
# paper's optimum [8.1, 5.0, 0.9, -0.5]e3 on the paper's 20^4 grid, side by side: hypervolumes
# beside the published 0.08 and 0.23, fig:monokernel (one row per design) and the resolution
# study at grids 8, 12, 16, 20, 24 (SPEC §9).
defaults:
  - /model@compare.models.baseline: monoped
  - /model@compare.models.optimum: monoped
  - override /model: monoped

grid: 20
compare:
  models:
    optimum:
      stiffness: [8100.0, 5000.0, 900.0, -500.0]
resolution:
  grids: [8, 12, 16, 20, 24]
