# The monoped's noise: one box over both action axes, alpha +-5 deg and lambda +-0.1 (no
# single-angle levels); modes and threshold as in pipeline/config/schema.py (RobustConfig)
defaults:
  - robust_schema
  - _self_
eta: []
boxes: [[5.0, 0.1]]
