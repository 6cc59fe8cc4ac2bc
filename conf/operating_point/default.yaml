# The operating point of 2-D-state models (fig:monokernel): state (y [m], xdot [m/s], the
# paper's [1, 1]), eta (noise half-width per action axis: alpha [deg], lambda; [5, 0.1]),
# samples (50 actions within eta of the fixed-point action, 50 more in [eta, 2 eta]), seed,
# inset_points (61 per axis: the inset's action grid), enabled (true: operating_point.enabled=false
# leaves it out). Schema: pipeline/stages/operating_point/config.py
defaults:
  - operating_point_schema
  - _self_
