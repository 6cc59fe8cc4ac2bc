# The embedded LocalCluster, the default: one worker per core (n_workers), threads for a run of
# at most 1,000,000 grid points and worker processes beyond (processes: null; true / false force).
# Other kinds: cluster=address (an existing scheduler), cluster=slurm / pbs / sge (worker
# batch jobs). cluster.address=tcp://HOST:PORT here works as cluster=address. Defaults:
# pipeline/config/schema.py (ClusterConfig)
defaults:
  - cluster_schema
  - _self_
