# The transition map: chunk_points (points per chunk = per Dask task, 16384), tol (the
# integrator's rtol = atol, 1e-10), and the edge refinement: refine (null = 64 on grids of
# 1600+ nodes on every axis, dense below; 0 = dense; k = grid lines every k nodes,
# refinement where the outcome changes, every filled successor pinned to the dense one's
# cell, so every set is the dense grid's; docs/method.md, 'Edge refinement'),
# refine_safety, refine_max_error.
# Defaults: pipeline/config/schema.py (TransitionConfig)
defaults:
  - transition_schema
  - _self_
