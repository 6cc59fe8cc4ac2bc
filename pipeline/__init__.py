"""Orchestration: Hydra entry (``__main__``), Dask fan-out, Zarr stores, cache and resume.

Pure stages live in :mod:`pipeline.stages`; numerical kernels in the ``models`` package.
"""
