"""Driver threads for work that only waits on the cluster (stages whose tasks run beside each
other's). A pool that fails or is interrupted does not wait for its other threads: they are
waiting on Dask futures, which the run's client releases as it closes."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor


@contextlib.contextmanager
def thread_pool(workers: int) -> Iterator[ThreadPoolExecutor]:
    """A ThreadPoolExecutor of ``workers`` threads; on leaving, it waits for them only if the
    block finished normally (an exception or Ctrl-C cancels what has not started)."""
    pool = ThreadPoolExecutor(max(1, workers))
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
