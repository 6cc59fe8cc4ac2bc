# Planar monoped (SPEC §9): parameters and axes default to models/monoped.py (Params, AXES).
# Run it on a small grid: python -m pipeline model=monoped grid=20 (20^4 = 160,000 points).
# Stiffness [k_v, k11, k22, kij]: model.stiffness=[8100,5000,900,-500]; switches: model.knee,
# model.rest, model.friction_mu, model.hip_fail_height.
defaults:
  - monoped_schema
  - override /robust@_global_.robust: box
  - _self_
