defaults:
  - blocks_schema
  - _self_
# the set computations (viable, robust, thresholds) work on row blocks of the grid of at most
# this many points, each a Dask task on the workers; a map of one block is done in the driver
points: 4000000
