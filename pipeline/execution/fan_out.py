"""The executor of chunked stores: the missing chunks of every plan fanned out on a Dask
client in one graph, each store finished (:func:`pipeline.stores.chunked.finish`) as soon as
all its chunks are in."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from pipeline.stores import cache, chunked
from pipeline.stores.chunked import ChunkedPlan

if TYPE_CHECKING:
    from distributed import Client


class StuckTask(RuntimeError):
    """A chunk task ran longer than ``cluster.task_timeout_s``."""


class _Watch:
    """When each unfinished task was first seen running (the scheduler's ``processing``):
    one running past the timeout is stuck."""

    def __init__(self, client: Client, timeout: float | None) -> None:
        self.client, self.timeout = client, timeout
        self.poll = None if timeout is None else min(2.0, max(timeout / 10, 0.05))
        self.since: dict[str, float] = {}

    def stuck(self) -> str | None:
        """The key of a task running past the timeout, if any."""
        if self.timeout is None:
            return None
        now = time.monotonic()
        running = {k for keys in self.client.processing().values() for k in keys}
        self.since = {k: self.since.get(k, now) for k in running}
        return next((k for k, t in self.since.items() if now - t > self.timeout), None)


def fan_out(plans: Sequence[ChunkedPlan], client: Client, progress: bool,
            task_timeout_s: float | None = None) -> None:
    """Map every plan's task over its missing chunks on ``client`` at once (one graph); finish
    each store as soon as all its chunks are in. A task running past ``task_timeout_s`` ends
    it (:class:`StuckTask`, naming the stage, the chunk and where it lies)."""
    from distributed import wait

    t0 = time.perf_counter()
    pending = {p.ref.url: len(p.todo) for p in plans}
    by_url = {p.ref.url: p for p in plans}
    results: dict[str, list[Any]] = {p.ref.url: [] for p in plans}
    remaining, owner = set(), {}
    for plan in plans:
        submitted = client.map(plan.task, list(plan.todo), job=plan.job, pure=False)
        remaining.update(submitted)
        owner.update({f.key: (plan.ref.url, chunk) for f, chunk in zip(submitted, plan.todo,
                                                                        strict=True)})
    total = sum(p.total for p in plans)
    names = sorted({p.stage.name for p in plans})
    bar = tqdm(total=total, initial=total - len(remaining), unit="chunk",
               disable=not progress, desc=f"{', '.join(names)} ({len(plans)} stores)",
               file=sys.stderr)
    watch = _Watch(client, task_timeout_s)
    # only unfinished futures are held: a lost worker's finished chunks must not be
    # recomputed (the scheduler reruns lost results that a client still references)
    while remaining:
        try:
            done, remaining = wait(remaining, timeout=watch.poll,
                                   return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        key = watch.stuck() if remaining else None
        if key is not None:
            client.cancel(list(remaining))
            bar.close()
            url, chunk = owner[key]
            plan = by_url[url]
            raise StuckTask(f"{plan.stage.name}: a chunk task ran longer than "
                            f"cluster.task_timeout_s={task_timeout_s:g} s: "
                            f"{plan.stage.describe(plan.job, chunk)} seems stuck (its "
                            "kernel never returned); the chunks done are kept")
        for future in done:
            url, _ = owner[future.key]
            results[url].append(future.result())  # re-raises a worker's error here
            future.release()
            bar.update(1)
            pending[url] -= 1
            if pending[url] == 0:
                chunked.finish(by_url[url], results.pop(url), time.perf_counter() - t0)
    bar.close()


def compute(plans: Sequence[ChunkedPlan], client: Callable[[], Client], progress: bool,
            task_timeout_s: float | None) -> None:
    """Compute what the plans lack, all in one Dask graph; ``client`` returns the open
    client, asked for only if a chunk is missing (a lazy client starts no cluster then)."""
    todo = [p for p in plans if p.todo]
    for plan in plans:
        if not plan.todo and not cache.is_complete(plan.ref.url):
            chunked.complete_flagged(plan)  # killed after its last chunk, before completion
    if todo:
        fan_out(todo, client(), progress, task_timeout_s)
