# NSLIP: parameters and axes default to models/nslip.py (Params, AXES); override any of them,
# e.g. model.energy=2000 model.axes.alpha.n=161
defaults:
  - nslip_schema
  - _self_
