"""The executor of chunked stores: the missing chunks of every plan fanned out on a Dask
client in one graph, each store finished (:func:`pipeline.stores.chunked.finish`) as soon as
all its chunks are in."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from pipeline.config.errors import ConfigError
from pipeline.execution.progress import Progress
from pipeline.stores import cache, chunked
from pipeline.stores.chunked import ChunkedPlan
from pipeline.stores.files import size_text

if TYPE_CHECKING:
    from distributed import Client


class StuckTask(RuntimeError):
    """A chunk task ran longer than ``cluster.task_timeout_s``."""

    #: the task runs on in a thread of this process (an embedded threads cluster)
    left_running: bool = False


def _executing(dask_worker: Any) -> list[str]:
    """The keys of the tasks a worker is running now (not those queued on it)."""
    return [str(ts.key) for ts in dask_worker.state.executing]


def _ask_workers(client: Client) -> dict[str, list[str]]:
    """What every worker executes. A worker leaving while it is asked (a cancelled batch
    job) is no error of the run, its tasks move on: its lost connection is dropped (and the
    scheduler's log line of it kept quiet); any other error is raised."""
    import logging

    scheduler_log = logging.getLogger("distributed.scheduler")
    level = scheduler_log.level
    scheduler_log.setLevel(logging.CRITICAL)
    try:
        answers = client.run(_executing, on_error="return")
    finally:
        scheduler_log.setLevel(level)
    for answer in answers.values():
        if isinstance(answer, BaseException) and not isinstance(answer, OSError):
            raise answer  # CommClosedError is an OSError
    return {w: a for w, a in answers.items() if not isinstance(a, BaseException)}


class _Watch:
    """When each task was first seen executing on a worker: one executing past the timeout
    is stuck."""

    def __init__(self, client: Client, timeout: float | None) -> None:
        self.client, self.timeout = client, timeout
        self.poll = None if timeout is None else min(2.0, max(timeout / 10, 0.05))
        self.since: dict[str, float] = {}
        self.checked = time.monotonic()

    def stuck(self) -> str | None:
        """The key of a task executing past the timeout, if any (asked every ``poll``)."""
        now = time.monotonic()
        if self.timeout is None or now - self.checked < self.poll:
            return None
        self.checked = now
        running = {k for keys in _ask_workers(self.client).values() for k in keys}
        self.since = {k: self.since.get(k, now) for k in running}
        return next((k for k, t in self.since.items() if now - t > self.timeout), None)


def fan_out(plans: Sequence[ChunkedPlan], client: Client, progress: bool,
            task_timeout_s: float | None = None) -> None:
    """Map every plan's task over its missing chunks on ``client`` at once (one graph); finish
    each store as soon as all its chunks are in. A task executing past ``task_timeout_s``
    ends it (:class:`StuckTask`, naming the stage, the chunk and where it lies)."""
    from distributed import as_completed

    t0 = time.perf_counter()
    pending = {p.ref.url: len(p.todo) for p in plans}
    by_url = {p.ref.url: p for p in plans}
    results: dict[str, list[Any]] = {p.ref.url: [] for p in plans}
    futures, owner = [], {}
    for plan in plans:
        submitted = client.map(plan.task, list(plan.todo), job=plan.job, pure=False)
        futures += submitted
        owner.update({f.key: (plan.ref.url, chunk) for f, chunk in zip(submitted, plan.todo,
                                                                        strict=True)})
    total = sum(p.total for p in plans)
    names = sorted({p.stage.name for p in plans})
    bar = Progress(total, f"{', '.join(names)} ({len(plans)} stores)", progress, "chunk",
                   initial=total - len(futures))
    completed = as_completed(futures)
    # hold no finished future: a lost worker's finished chunks must not be recomputed (the
    # scheduler reruns lost results that a client still references)
    unfinished = {f.key: f for f in futures}
    futures.clear()
    watch = _Watch(client, task_timeout_s)
    while not completed.is_empty():
        done = completed.next_batch(block=watch.timeout is None)
        if not done:
            time.sleep(0.02)
        key = watch.stuck()
        if key is not None:
            client.cancel(list(unfinished.values()))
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
            unfinished.pop(future.key, None)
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
            chunked.finish(plan, [], 0.0)  # killed after its last chunk, before completion
    if todo:
        opened = client()
        refuse_beyond_workers(todo, opened)
        fan_out(todo, opened, progress, task_timeout_s)


def refuse_beyond_workers(plans: Sequence[ChunkedPlan], client: Client) -> None:
    """Raise ConfigError (before any task runs) if a plan's chunk task would need more
    memory than a worker thread has: its worker's ``memory_limit`` over its threads (one
    task each)."""
    workers = client.scheduler_info().get("workers", {}).values()
    limits = [w["memory_limit"] / max(1, w.get("nthreads", 1)) for w in workers
              if w.get("memory_limit")]
    if not limits:  # no limit set on any worker
        return
    have = min(limits)
    for plan in plans:
        need = plan.stage.task_memory_bytes()
        if need > have:
            raise ConfigError(
                f"{plan.stage.chunk_key}: a {plan.stage.name} chunk task needs about "
                f"{size_text(need)} of memory (estimated), more than the "
                f"{size_text(have)} a worker thread has (its memory_limit over its "
                "threads); smaller chunks need less")
