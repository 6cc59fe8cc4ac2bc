# Set computations in blocks: points (4,000,000 grid points per block, one task each).
# Defaults: pipeline/schema.py (BlocksConfig)
defaults:
  - blocks_schema
  - _self_
