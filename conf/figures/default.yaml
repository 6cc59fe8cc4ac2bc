# Figures: dpi (200), pdf (false: PNG only), max_pixels (1000: maps with more nodes per axis
# are drawn from every k-th node, k = ceil(n / max_pixels)). Defaults: pipeline/schema.py
defaults:
  - figures_schema
  - _self_
