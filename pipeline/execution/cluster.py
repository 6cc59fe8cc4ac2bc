"""The Dask client a run computes on: an embedded LocalCluster, or an existing scheduler
(opened lazily: a run whose stores are all cached starts none)."""

from __future__ import annotations

import atexit
import dataclasses
import logging
import multiprocessing
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from dask.system import CPU_COUNT

from pipeline.config.schema import BATCH_KINDS, ClusterConfig, ConfigError
from pipeline.execution.fan_out import StuckTask

if TYPE_CHECKING:  # distributed is imported when a run first needs a client
    from distributed import Client

log = logging.getLogger(__name__)


@contextmanager
def dask_client(cfg: ClusterConfig) -> Iterator[Client]:
    """Connect to ``cfg.address``, submit worker jobs (``cfg.kind`` slurm / pbs / sge), or
    start a LocalCluster sized to the machine."""
    import distributed  # noqa: F401  (its import configures its loggers: first, then quiet them)

    # The scheduler and client log every start and stop at INFO; keep the run's log to stages.
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.WARNING)
    try:
        with _client(cfg) as client:
            yield client
    finally:
        quiet.setLevel(level)


@contextmanager
def _client(cfg: ClusterConfig) -> Iterator[Client]:
    from distributed import Client, LocalCluster

    if cfg.kind in BATCH_KINDS:
        from pipeline.execution.batch import batch_client

        with batch_client(cfg) as client:
            yield client
        return
    if cfg.address:
        try:
            client = Client(cfg.address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cluster.address: cannot connect to {cfg.address} "
                              f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
        log.info("dask: connected to %s (%d workers)", cfg.address,
                 len(client.scheduler_info().get("workers", {})))
        try:
            yield client
        finally:
            client.close()
        return
    # A daemonic process (e.g. a Hydra launcher's worker) may not have children: use threads.
    # The kernels release the GIL, so threads compute in parallel too.
    processes = cfg.processes is not False and not multiprocessing.current_process().daemon
    n = cfg.n_workers or CPU_COUNT
    with _children_ignore_interrupts():
        cluster = LocalCluster(n_workers=n if processes else 1,
                               threads_per_worker=1 if processes else n, processes=processes,
                               dashboard_address=cfg.dashboard_address,
                               # the workers' and nannies' own logs: critical only. What
                               # goes wrong in a task reaches the driver as its exception;
                               # the rest (a cancelled task at Ctrl-C, heartbeats to a
                               # scheduler that is closing) is not news to the user
                               silence_logs=logging.CRITICAL)
    client = Client(cluster)
    log.info("dask: embedded LocalCluster, %d %s; dashboard %s", n,
             "worker processes" if processes else "threads", dashboard_link(client, cfg))
    left = False
    try:
        yield client
    except StuckTask as exc:
        # a thread that never returns cannot be stopped, and closing the cluster would wait
        # 30 s for it: the cluster is left to the end of the process (the command line
        # ends it at once, ``exc.left_running``)
        left = exc.left_running = not processes
        raise
    finally:
        if not left:
            # a worker still busy when the run ends (a cancelled task, a loaded host) is
            # killed by its nanny after 4 s with a warning: the run's results are in
            nanny = logging.getLogger("distributed.nanny")
            level = nanny.level
            nanny.setLevel(logging.ERROR)
            try:
                client.close()
                cluster.close()
            finally:
                nanny.setLevel(level)


def dashboard_link(client: Client, cfg: ClusterConfig) -> str:
    """Where the embedded cluster's dashboard answers. Dask formats its link from the
    scheduler's address, which for threads is an in-process one named after the host, not
    the address the dashboard listens on (``cfg.dashboard_address``)."""
    from distributed.utils import format_dashboard_link

    server = getattr(getattr(getattr(client, "cluster", None), "scheduler", None),
                     "http_server", None)
    host = cfg.dashboard_address.rpartition(":")[0].strip("[]")
    if server is None or not server.port or host in ("", "0.0.0.0", "::"):
        return client.dashboard_link
    return format_dashboard_link(f"[{host}]" if ":" in host else host, server.port)


@contextmanager
def _children_ignore_interrupts() -> Iterator[None]:
    """Start worker processes with SIGINT and SIGTERM ignored (a disposition they inherit):
    Ctrl-C reaches the whole process group, and only the driver should act on it, closing the
    cluster itself instead of every worker printing its own traceback."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield  # signals can only be set from the main thread
        return
    saved = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


#: grid points up to which ``cluster.processes: null`` means threads
THREADS_UP_TO_POINTS = 1_000_000


def workers_for(cfg: ClusterConfig, points: int | None) -> ClusterConfig:
    """``cfg`` with ``processes`` decided where it is null: threads for a run of at most
    THREADS_UP_TO_POINTS grid points (a worker process costs seconds to start and loads every
    kernel again; the kernels release the GIL), processes for a larger run or one of unknown
    size (``points`` None)."""
    if cfg.processes is not None or cfg.kind != "local" or cfg.address:
        return cfg  # chosen, or not an embedded cluster (the key is only for one)
    return dataclasses.replace(cfg, processes=points is None or points > THREADS_UP_TO_POINTS)


#: clients kept open for the process by ``lazy_client(shared=True)``, by cluster config
_SHARED: dict[str, Client] = {}
_SHARED_STACK = ExitStack()


def close_shared() -> None:
    """Close the clients (and embedded clusters) shared between the runs of this process."""
    _SHARED.clear()
    _SHARED_STACK.close()


@contextmanager
def lazy_client(cfg: ClusterConfig, shared: bool = False) -> Iterator[Callable[[], Client]]:
    """A function returning one Dask client for ``cfg``, opened on first use: a run whose
    stores are all cached starts no cluster. Closed at the end, or with ``shared`` kept for
    the next run of the process with the same ``cfg`` (the jobs of a Hydra multirun: one
    embedded cluster for all of them, not one per job) until :func:`close_shared` or exit."""
    closed = False
    with ExitStack() as stack:
        opened: list[Any] = []
        lock = threading.Lock()  # the analysis' threads may ask for it first at once

        def get() -> Client:
            with lock:
                if closed:  # a thread a failed run left behind: never start a cluster
                    raise RuntimeError("the run's Dask client is closed")
                return _get()

        def _get() -> Client:
            if not opened:
                if shared:
                    # a multirun's jobs share one cluster, also where their sizes chose
                    # threads for one and processes for another (a matter of speed only)
                    key = repr(dataclasses.replace(cfg, processes=None))
                    if key not in _SHARED or _SHARED[key].status != "running":
                        if not _SHARED:
                            atexit.register(close_shared)
                        _SHARED[key] = _SHARED_STACK.enter_context(dask_client(cfg))
                    else:
                        log.info("dask: the cluster of the previous job, dashboard %s",
                                 dashboard_link(_SHARED[key], cfg))
                    opened.append(_SHARED[key])
                else:
                    opened.append(stack.enter_context(dask_client(cfg)))
            return opened[0]

        try:
            yield get
        except StuckTask as exc:
            # a multirun's shared threads cluster: its close (at exit) would wait for the
            # stuck thread too
            if shared and opened and getattr(opened[0].cluster, "processes", True) is False:
                exc.left_running = True
            raise
        finally:
            with lock:
                closed = True


def check_scheduler(address: str | None, timeout: float = 5.0) -> None:
    """Prove a TCP scheduler address accepts connections and answers as a Dask scheduler,
    before a run creates any store (a refused port would otherwise surface only when the run
    connects, after its templates; another server on the port made the client wait for ever)."""
    if not address or "://" not in address:
        return  # null: the embedded cluster; no scheme: resolve's message
    scheme = address.split("://", 1)[0]
    if scheme not in ("tcp", "tls"):
        return  # not a plain TCP transport (inproc, ucx, ...): left to Dask
    try:
        url = urlsplit(address)
        host, port = url.hostname, url.port or 8786
    except ValueError:
        host = None
    if not host:
        raise ConfigError(f"cluster.address: expected tcp://HOST:PORT (got '{address}')")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise ConfigError(f"cluster.address: cannot connect to {address} within {timeout:g} s "
                          f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
    import asyncio

    try:
        kind = asyncio.run(asyncio.wait_for(_identity(address), 2 * timeout))
    except Exception as exc:  # a timeout, or a reply that is not Dask's protocol
        kind = type(exc).__name__
    if kind != "Scheduler":
        raise ConfigError(f"cluster.address: {address} accepts connections but does not answer "
                          f"as a Dask scheduler within {2 * timeout:g} s ({kind})")


async def _identity(address: str) -> str | None:
    """What the server at ``address`` says it is (a Dask scheduler: "Scheduler")."""
    from distributed.comm import connect

    comm = await connect(address)
    try:
        await comm.write({"op": "identity", "reply": True})
        return (await comm.read()).get("type")
    finally:
        comm.abort()
