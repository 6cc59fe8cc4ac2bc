"""The Dask client a run computes on: an embedded LocalCluster, or an existing scheduler."""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Iterator
from contextlib import contextmanager

from distributed import Client, LocalCluster

from pipeline.config import ClusterConfig

log = logging.getLogger(__name__)


@contextmanager
def dask_client(cfg: ClusterConfig) -> Iterator[Client]:
    """Connect to ``cfg.address``, or start a LocalCluster sized to the machine."""
    if cfg.address:
        client = Client(cfg.address)
        log.info("dask: connected to %s (%d workers)", cfg.address,
                 len(client.scheduler_info().get("workers", {})))
        try:
            yield client
        finally:
            client.close()
        return
    # A daemonic process (e.g. a Hydra launcher's worker) may not have children: use threads.
    # The kernels release the GIL, so threads compute in parallel too.
    processes = cfg.processes and not multiprocessing.current_process().daemon
    n = cfg.n_workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n if processes else 1,
                           threads_per_worker=1 if processes else n, processes=processes,
                           dashboard_address=":0", silence_logs=logging.WARNING)
    client = Client(cluster)
    log.info("dask: embedded LocalCluster, %d %s; dashboard %s", n,
             "worker processes" if processes else "threads", client.dashboard_link)
    try:
        yield client
    finally:
        client.close()
        cluster.close()
