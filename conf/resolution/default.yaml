# Resolution study: grids (e.g. [8, 12, 16, 20]; empty: no study; the monoped experiments set
# it), refine (the edge refinement's k of the study's maps; null: the run's transition.refine;
# the hypervolume is the dense map's either way). The report gives the limit through the three
# largest grids. Defaults: pipeline/config/schema.py (ResolutionConfig)
defaults:
  - resolution_schema
  - _self_
