# Switch study: each variant's model settings applied to every main model, side by side;
# e.g. variants: {bilateral: {model: {contact: bilateral_until_bottom}},
#                 split: {grid_split: {y: 10, xdot: 10, alpha: 40, lambda: 40}}}
defaults:
  - switches_schema
  - _self_
