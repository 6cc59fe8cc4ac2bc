defaults:
  - transition_schema
  - _self_
chunk_points: 16384   # points per chunk = per Dask task
tol: 1.0e-10          # integrator rtol = atol
