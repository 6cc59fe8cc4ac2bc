# Robust sets: noise levels eta (half-width of the action-noise box, in the action axis' config
# unit: degrees of alpha; robust.eta_deg, the earlier name, is accepted for an axis in degrees),
# noise boxes (several action axes), modes, and whether to report each mode's threshold.
# Defaults: pipeline/config/schema.py (RobustConfig); e.g. robust.eta=[0,5,10] robust.modes=[one_step]
defaults:
  - robust_schema
  - _self_
