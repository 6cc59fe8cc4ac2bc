# Figures: dpi (200), pdf / svg (false: PNG only), width (paper: each figure as wide as in
# the paper; column: 3.5 in; text: 7.16 in; type >= 7 pt at that size), style (paper;
# publication: no titles, they go into captions.md with the noise applied, no code names or
# unrounded numbers; or a Matplotlib style over paper), max_pixels (1000: maps with more nodes per axis
# are drawn from every k-th node, k = ceil(n / max_pixels)), noise_levels ([]: the levels of
# fig:robustNoiseLevels where some S_R is not empty, and the first where all are; or a list
# taken from robust.eta). Defaults: pipeline/config/schema.py
defaults:
  - figures_schema
  - _self_
