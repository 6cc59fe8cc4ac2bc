# embedded LocalCluster sized to the machine; set address to use an existing scheduler
defaults:
  - cluster_schema
  - _self_
address: null
n_workers: null
processes: true
