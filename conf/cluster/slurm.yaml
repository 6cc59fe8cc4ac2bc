# Dask workers as Slurm batch jobs (dask-jobqueue): the scheduler runs in this process, each
# job one worker of `cores` threads, between minimum_jobs and maximum_jobs adaptively.
# Keys and defaults: pipeline/config/schema.py (ClusterConfig); docs/hpc.md.
#   python -m pipeline cluster=slurm cluster.queue=short cluster.account=mylab \
#       cluster.cores=8 cluster.memory=16GB cluster.walltime=02:00:00 cluster.maximum_jobs=10
#   python -m pipeline cluster=slurm cluster.dry_run=true    # print the job script only
defaults:
  - cluster_schema
  - _self_

kind: slurm
