defaults:
  - figures_schema
  - _self_
dpi: 200
pdf: false
