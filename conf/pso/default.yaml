# Particle swarm over the monoped's virtual leg compliance (paper Sec. V-C); +experiment=optimize
# enables it. parameter (stiffness = [k_v N/m, k11, k22, kij Nm/rad]), box ([lo, hi] per
# component, in the parameter's order), particles (25), seed, grid (the fitness grid: 20^4 =
# 160,000 points, the paper's), tol (stop when the variance of the current fitness values falls
# below 1e-5), max_iter (30), designs (put beside the optimum: the baseline and the paper's
# optimum), linear_kv (the control experiment's linear springs). Defaults: pipeline/config/schema.py
defaults:
  - pso_schema
  - _self_
