# The damped SLIP's operating point (the fixed-point action of one state and noisy actions
# around it, fig:monokernel): y = 1 m, xdot = 5 m/s; noise half-widths alpha 1.5 deg, lambda
# 0.06 (the smallest box of ../robust/damped_slip.yaml). Other keys: pipeline/config/schema.py
# (OperatingPointConfig).
defaults:
  - operating_point_schema
  - _self_
state: [1.0, 5.0]
eta: [1.5, 0.06]
