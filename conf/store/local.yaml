# Where the stores live: store.root, a local path or fsspec URL (e.g. s3://bucket/cache);
# default $VIABILITY_SWEEPS_CACHE, else ~/.cache/viability-sweeps: one cache for the command
# line and the API wherever they run (pipeline/config/schema.py, StoreConfig)
defaults:
  - store_schema
  - _self_
