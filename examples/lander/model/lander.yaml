# A model of one's own with two state axes and one thrust action: the hovering lander of
# ../lander.py (see README.md beside it).
#   python -m pipeline "hydra.searchpath=[file://DIR]" model=lander
# with DIR the directory holding lander.py and model/lander.yaml.
defaults:
  - override /robust@_global_.robust: lander
  - _self_

name: lander             # = lander.MODEL.name
module: lander           # the module's import path (here: DIR/lander.py)

gravity: 1.62            # g, m/s^2
period: 0.5              # T, s (the thrust is held this long per step)
h_lo: 10.0               # the altitude band's floor, m
h_hi: 100.0              # its ceiling, m
axes:                    # lo, hi in the axis' unit; n: null = the top-level grid
  h: {lo: 10.0, hi: 100.0, n: 61}     # altitude, m
  v: {lo: -12.0, hi: 12.0, n: 49}     # vertical velocity, m/s (up positive)
  u: {lo: 0.0, hi: 3.24, n: 11}       # thrust acceleration, m/s^2 (g = 1.62 on node 5)
