# The bifurcation diagram of models with one state axis and one action axis (paper §II-B,
# Fig. 2): the passive map's fixed points per action, their stability, the folds and the
# basins of attraction, cached like every store. enabled (true): bifurcation.enabled=false
# leaves it out. Schema: pipeline/stages/bifurcation/config.py
defaults:
  - bifurcation_schema
  - _self_
