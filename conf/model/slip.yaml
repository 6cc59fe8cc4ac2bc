# SLIP: parameters and axes default to models/slip.py (Params, AXES); override any of them,
# e.g. model.energy=2000 model.axes.alpha.n=161
defaults:
  - slip_schema
  - _self_
