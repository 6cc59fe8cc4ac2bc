# The damped SLIP's action noise: boxes over (alpha [deg], lambda), no single-angle levels.
# Multiples of (1.5 deg, 0.06): 1, 2 and 3 action nodes to each side on the 20-node grid
# (spacing 25/19 = 1.32 deg and 1/19 = 0.053); a box narrower than a spacing is 0 nodes, so
# on coarser grids the first boxes leave the sets as they are. Modes and threshold: the
# defaults of pipeline/config/schema.py (RobustConfig).
defaults:
  - robust_schema
  - _self_
eta: []
boxes: [[1.5, 0.06], [3.0, 0.12], [4.5, 0.18]]
