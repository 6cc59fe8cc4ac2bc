defaults:
  - figures_schema
  - _self_
dpi: 200
pdf: false
max_pixels: 1000  # maps with more nodes per axis are drawn from every k-th node (k = ceil(n / max_pixels))
