# The lander's thrust noise, in m/s^2 (its action's unit): half-widths of 1, 2 and 3 thrust
# nodes on the 11-node axis (spacing 0.324 m/s^2). Modes and threshold: the defaults of
# pipeline/config/schema.py (RobustConfig).
defaults:
  - robust_schema
  - _self_
eta: [0.35, 0.7, 1.0]
