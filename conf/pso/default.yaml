# particle swarm over the monoped's virtual leg compliance (SPEC §9 PSO); +experiment=optimize
defaults:
  - pso_schema
  - _self_
enabled: false
parameter: stiffness      # model.stiffness = [k_v N/m, k11, k22, kij Nm/rad]
box:                      # [lo, hi] per component, in the parameter's order
  k_v: [2000.0, 16000.0]
  k11: [0.0, 10000.0]
  k22: [0.0, 10000.0]
  kij: [-2000.0, 2000.0]
particles: 25
seed: 0
grid: 20                  # fitness grid: 20^4 = 160,000 points, the paper's
tol: 1.0e-5               # stop when the variance of the current fitness values falls below
max_iter: 30
designs:                  # put beside the optimum, on the same grid
  baseline: [8000.0, 0.0, 0.0, 0.0]
  paper_optimum: [8100.0, 5000.0, 900.0, -500.0]
linear_kv: [2000.0, 4000.0, 8000.0, 16000.0, 24000.0, 32000.0, 48000.0, 64000.0]  # control
