"""Driver threads for work that only waits on the cluster (stages whose tasks run beside each
other's). A pool that fails or is interrupted does not wait for its other threads: they are
waiting on Dask futures, which the run's client releases as it closes. And the driver's own
long computations (:func:`interruptible`) in a thread of their own, so that a signal is acted
on at once."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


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


WAIT_S = 0.1  #: how often the main thread wakes while it waits (a signal is acted on then)


def interruptible(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` in a daemon thread, waited for in short sleeps: Ctrl-C and
    SIGTERM reach the main thread within ``WAIT_S`` even while ``fn`` is inside a long native
    call (a sparse solve), and the process may exit without waiting for it. Off the main
    thread (signals go to the main thread only) ``fn`` runs in place."""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    done = threading.Event()
    outcome: list[Any] = []

    def target() -> None:
        try:
            outcome.append((True, fn(*args, **kwargs)))
        except BaseException as exc:  # noqa: BLE001 (re-raised in the caller's thread)
            outcome.append((False, exc))
        finally:
            done.set()

    threading.Thread(target=target, name=getattr(fn, "__qualname__", "interruptible"),
                     daemon=True).start()
    while not done.wait(WAIT_S):  # each wake-up lets a pending signal's handler run
        continue
    ok, value = outcome[0]
    if not ok:
        raise value
    return value
