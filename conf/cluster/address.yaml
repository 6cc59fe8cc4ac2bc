# An existing Dask scheduler: python -m pipeline cluster=address cluster.address=tcp://HOST:8786
# (its workers must import this package and reach store.root). Defaults:
# pipeline/config/schema.py (ClusterConfig)
defaults:
  - cluster_schema
  - _self_

kind: address
