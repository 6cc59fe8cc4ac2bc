# The embedded LocalCluster (one worker process per core), unless cluster.address names an
# existing scheduler (tcp://HOST:PORT); n_workers, processes. Defaults: pipeline/config/schema.py
defaults:
  - cluster_schema
  - _self_
