# Set computations in blocks: points (4,000,000 grid points per block, one task each), pairs
# (64,000,000 viable pairs per task of the robustness margin, about 2 GB on its worker).
# Defaults: pipeline/config/schema.py (BlocksConfig)
defaults:
  - blocks_schema
  - _self_
