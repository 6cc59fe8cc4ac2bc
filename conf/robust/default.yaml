defaults:
  - robust_schema
  - _self_
# noise levels: half-width of the action-noise box, in degrees of alpha
eta_deg: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0]
modes: [invariant, one_step]
threshold: true   # report each mode's noise threshold (the robustness margin's maximum)
