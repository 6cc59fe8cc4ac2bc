# Where the stores live: store.root, a local path or fsspec URL (e.g. s3://bucket/cache);
# default outputs/cache (pipeline/config/schema.py, StoreConfig)
defaults:
  - store_schema
  - _self_
