# Resolution study: grids (e.g. [8, 12, 16, 20]; empty: no study; the monoped experiments set
# it). Defaults: pipeline/config/schema.py (ResolutionConfig)
defaults:
  - resolution_schema
  - _self_
