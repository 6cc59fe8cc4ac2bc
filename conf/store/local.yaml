defaults:
  - store_schema
  - _self_
root: outputs/cache   # local path or fsspec URL (e.g. s3://bucket/cache)
