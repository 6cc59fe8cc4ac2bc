# Robust sets: noise levels eta_deg (half-width of the action-noise box, degrees of alpha),
# noise boxes (several action axes), modes, and whether to report each mode's threshold.
# Defaults: pipeline/schema.py (RobustConfig); e.g. robust.eta_deg=[0,5,10] robust.modes=[one_step]
defaults:
  - robust_schema
  - _self_
