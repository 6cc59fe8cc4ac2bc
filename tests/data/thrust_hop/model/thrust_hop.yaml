# The test model of tests/data/thrust_hop/thrust_hop.py (apex height h in m, thrust u in m/s^2)
name: thrust_hop
module: thrust_hop
retention: 0.8
gain: 0.5
h_min: 0.3
h_max: 2.25
axes:
  h: {lo: 0.3, hi: 2.25, n: 40}
  u: {lo: 0.0, hi: 0.8, n: 17}
