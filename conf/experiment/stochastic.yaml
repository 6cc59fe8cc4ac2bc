# @package _global_
# python -m pipeline +experiment=stochastic : beyond the paper, SLIP and NSLIP on the paper's
# 800 x 800 grid side by side with the expected steps before a fall under random action noise
# at the robust sets' levels (fig:stochastic beside fig:setsize), and N against the invariant
# S_R in the report (docs/method.md, 'Stochastic robustness'). Gaussian noise instead:
# stochastic.noise=gaussian (the levels are then standard deviations).
defaults:
  - /model@compare.models.slip: slip
  - /model@compare.models.nslip: nslip
  - override /model: nslip

grid: 800
stochastic:
  enabled: true

hydra:  # its own run directory
  run:
    dir: outputs/runs/stochastic/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
