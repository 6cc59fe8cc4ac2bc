"""A signal reaches the driver within a fraction of a second even while a stage sits in a long
native call (a sparse solve of the stochastic stage): such work runs through
:func:`pipeline.execution.threads.interruptible`, in a thread of its own, while the main
thread waits in short sleeps and acts on the signal."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

from pipeline.execution.threads import WAIT_S, interruptible


class Signalled(Exception):
    """Raised by the test's SIGUSR1 handler."""


def _laplacian(n: int) -> scipy.sparse.csc_matrix:
    """The 5-point Laplacian on an n x n grid: a solve with natural ordering fills in, long."""
    one = scipy.sparse.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = scipy.sparse.identity(n)
    return (scipy.sparse.kron(one, eye) + scipy.sparse.kron(eye, one)).tocsc()


def _solve(a: scipy.sparse.csc_matrix) -> np.ndarray:
    return scipy.sparse.linalg.spsolve(a, np.ones(a.shape[0]), permc_spec="NATURAL")


def _signal_after(delay: float) -> None:
    threading.Timer(delay, signal.raise_signal, (signal.SIGUSR1,)).start()


@pytest.fixture
def handler():
    def raise_signalled(signum, frame):
        raise Signalled

    saved = signal.signal(signal.SIGUSR1, raise_signalled)
    yield
    signal.signal(signal.SIGUSR1, saved)


def _seconds_until_signalled(call) -> float:
    t0 = time.perf_counter()
    _signal_after(0.3)
    with pytest.raises(Signalled):
        call()
        time.sleep(5)  # the call ended before the signal: it must still arrive
    return time.perf_counter() - t0


def test_a_signal_ends_the_wait_for_a_long_native_solve(handler):
    for n in (230, 300, 380, 480, 600):  # a solve of about 3 s here; larger on a faster one
        a = _laplacian(n)
        t0 = time.perf_counter()
        _solve(a)
        solve_s = time.perf_counter() - t0
        if solve_s >= 2.5:
            break
    assert solve_s >= 2.5, "no solve long enough to tell the two waits apart"
    # in the main thread the handler runs only once the native call returns (the same solve
    # varies by about a third beside the other tests' load)
    direct = _seconds_until_signalled(lambda: _solve(a))
    assert direct > 0.6 * solve_s
    # through interruptible at once, the solve abandoned in its daemon thread
    waited = _seconds_until_signalled(lambda: interruptible(_solve, a))
    assert waited < 0.3 + 5 * WAIT_S + 0.5 < 0.6 * solve_s


def test_interruptible_returns_and_raises_as_the_call_does():
    assert interruptible(lambda x, y=1: x + y, 2, y=3) == 5
    with pytest.raises(ZeroDivisionError):
        interruptible(lambda: 1 / 0)
    seen = []
    thread = threading.Thread(target=lambda: seen.append(interruptible(
        threading.current_thread)))
    thread.start()
    thread.join()
    assert seen == [thread]  # off the main thread it runs in place


def test_the_stochastic_solves_of_a_run_are_off_the_main_thread(monkeypatch, tmp_path):
    """A run's stages that are not background ones run through interruptible: the stochastic
    stage's solves happen in another thread than the main one."""
    from pipeline import api
    from pipeline.algorithms import mfpt

    where = []
    solve = mfpt.expected_steps

    def recording(*args, **kwargs):
        where.append(threading.current_thread() is threading.main_thread())
        return solve(*args, **kwargs)

    monkeypatch.setattr(mfpt, "expected_steps", recording)
    api.compute("slip", grid=12, overrides=["stochastic.enabled=true", "stochastic.levels=[0,5]",
                                            "robust.eta=[0,5]", "figures.dpi=20"],
                store_root=tmp_path / "cache", out_dir=tmp_path / "out")
    assert where and not any(where)
