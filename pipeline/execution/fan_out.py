"""The executor of chunked stores: the missing chunks of every plan fanned out on a Dask
client in one graph, each store finished (:func:`pipeline.stores.chunked.finish`) as soon as
all its chunks are in."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from pipeline.config.schema import ClusterConfig
from pipeline.stores import cache, chunked
from pipeline.stores.chunked import ChunkedPlan

if TYPE_CHECKING:
    from distributed import Client


def fan_out(plans: Sequence[ChunkedPlan], client: Client, progress: bool) -> None:
    """Map every plan's task over its missing chunks on ``client`` at once (one graph); finish
    each store as soon as all its chunks are in."""
    from distributed import as_completed

    t0 = time.perf_counter()
    pending = {p.ref.url: len(p.todo) for p in plans}
    by_url = {p.ref.url: p for p in plans}
    results: dict[str, list[Any]] = {p.ref.url: [] for p in plans}
    futures, owner = [], {}
    for plan in plans:
        submitted = client.map(plan.task, list(plan.todo), job=plan.job, pure=False)
        futures += submitted
        owner.update({f.key: plan.ref.url for f in submitted})
    total = sum(p.total for p in plans)
    names = sorted({p.stage.name for p in plans})
    bar = tqdm(total=total, initial=total - len(futures), unit="chunk", disable=not progress,
               desc=f"{', '.join(names)} ({len(plans)} stores)", file=sys.stderr)
    completed = as_completed(futures)
    futures.clear()  # hold no finished future: a lost worker's finished chunks must not be
    # recomputed (the scheduler reruns lost results that a client still references)
    for future in completed:
        url = owner[future.key]
        results[url].append(future.result())  # re-raises a worker's error here
        future.release()
        bar.update(1)
        pending[url] -= 1
        if pending[url] == 0:
            chunked.finish(by_url[url], results.pop(url), time.perf_counter() - t0)
    bar.close()


def compute(plans: Sequence[ChunkedPlan], cluster: ClusterConfig, progress: bool,
            client: Callable[[], Client] | None = None) -> None:
    """Compute what the plans lack, all in one Dask graph (no cluster if nothing is missing).

    ``client``: a function returning an open client to reuse (e.g. across the iterations of
    an optimization); by default a client for ``cluster`` is opened for this call only."""
    todo = [p for p in plans if p.todo]
    for plan in plans:
        if not plan.todo and not cache.is_complete(plan.ref.url):
            chunked.complete_flagged(plan)  # killed after its last chunk, before completion
    if todo and client is not None:
        fan_out(todo, client(), progress)
    elif todo:
        from pipeline.execution.cluster import dask_client  # Dask only when there is work

        with dask_client(cluster) as opened:
            fan_out(todo, opened, progress)
