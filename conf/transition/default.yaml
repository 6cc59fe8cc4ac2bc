# The transition map: chunk_points (points per chunk = per Dask task, 16384) and tol (the
# integrator's rtol = atol, 1e-10). Defaults: pipeline/schema.py (TransitionConfig)
defaults:
  - transition_schema
  - _self_
