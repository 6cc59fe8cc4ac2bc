# resolution study: the hypervolume |Q_V| / |Q| of every main model at each of these grids
defaults:
  - resolution_schema
  - _self_
grids: []   # e.g. [8, 12, 16, 20] (the monoped experiments set it)
