# Planar monoped (README "The monoped"): parameters and axes default to models/monoped/params.py
# (Params, AXES). Run it: python -m pipeline model=monoped grid=20 (20^4 = 160,000 points), or
# grid_split=states10_actions40 (10 x 10 x 40 x 40). Stiffness [k_v, k11, k22, kij]:
# model.stiffness=[8100,5000,900,-500]; switches: model.contact, model.friction_mu,
# model.max_slide, model.friction_load, model.max_contacts, model.flight_control, model.knee,
# model.rest, model.hip_fail_height (the paper's no-slip reading:
# model.contact=unilateral model.friction_mu=null).
defaults:
  - monoped_schema
  - override /robust@_global_.robust: box
  - _self_
