# @package _global_
# python -m pipeline +experiment=monoped_paper : the monoped's baseline [8, 0, 0, 0]e3 and the
# paper's optimum [8.1, 5.0, 0.9, -0.5]e3 on the paper's 20^4 grid, side by side: hypervolumes
# beside the published 0.08 and 0.23, fig:monokernel (the designs side by side), the resolution
# study at grids 8 to 40 with the limit of the hypervolume, and the switch study: both designs under every modelling
# reading the paper leaves open (contact, friction, flight control, grid split), one at a time
# from the default model.
defaults:
  - /model@compare.models.baseline: monoped
  - /model@compare.models.optimum: monoped
  - override /model: monoped

grid: 20
compare:
  models:
    optimum:
      stiffness: [8100.0, 5000.0, 900.0, -500.0]
resolution:  # to 40^4 (2.56 M points), refined (the same Q_V), and the limit through 24, 32, 40
  grids: [8, 12, 16, 20, 24, 32, 40]
  refine: 8
switches:
  variants:  # from the default (complete contact, mu 0.8, slides up to 0.1 m, computed torque)
    friction_1.0: {model: {friction_mu: 1.0}}
    friction_0.6: {model: {friction_mu: 0.6}}
    no_slide_limit: {model: {max_slide: null}}
    pd_flight_control: {model: {flight_control: pd}}
    split_10x10x40x40: {grid_split: {y: 10, xdot: 10, alpha: 40, lambda: 40}}
    no_slip_unilateral: {model: {contact: unilateral, friction_mu: null}}
    no_slip_bilateral: {model: {contact: bilateral_until_bottom, friction_mu: null}}
    earlier_reading: {model: {contact: bilateral_until_bottom, friction_mu: null, flight_control: pd}}

hydra:  # its own run directory (not the main model's)
  run:
    dir: outputs/runs/monoped_paper/grid${grid}/${now:%Y-%m-%d_%H-%M-%S}
