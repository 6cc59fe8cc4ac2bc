# robust sets for models with several action axes: noise boxes, one half-width per axis
defaults:
  - robust_schema
  - _self_
eta_deg: []
boxes: [[5.0, 0.1]]   # the monoped: alpha +-5 deg, lambda +-0.1
modes: [invariant, one_step]
threshold: true
