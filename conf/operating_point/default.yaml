# fixed-point action at one state, and noisy actions around it (fig:monokernel); used by
# models with as many action axes as state axes (the monoped: (alpha, lambda) for (y, xdot))
defaults:
  - operating_point_schema
  - _self_
state: [1.0, 1.0]   # y [m], xdot [m/s]: the paper's operating point
eta: [5.0, 0.1]     # noise half-width per action axis: alpha [deg], lambda
samples: 50         # actions uniform within eta of the fixed-point action, 50 more in [eta, 2 eta]
seed: 0
inset_points: 61    # action grid of the inset (per axis), simulated at the state itself
