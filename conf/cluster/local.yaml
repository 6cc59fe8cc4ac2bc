# The embedded LocalCluster (one worker process per core; n_workers, processes), the default.
# Other kinds: cluster=address (an existing scheduler), cluster=slurm / pbs / sge (worker
# batch jobs). cluster.address=tcp://HOST:PORT here works as cluster=address. Defaults:
# pipeline/config/schema.py (ClusterConfig)
defaults:
  - cluster_schema
  - _self_
