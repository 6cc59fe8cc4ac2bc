"""The pipeline on an existing Dask cluster (``cluster.address``): a real ``dask scheduler`` and
``dask worker`` processes, the same stores bit for bit as the embedded LocalCluster, and a run
that survives a worker SIGKILLed mid-stage.

What a cluster needs for ``python -m pipeline ... cluster.address=tcp://HOST:PORT``:

* the project importable by every worker, because the tasks call ``pipeline.stages.transition.store.
  write_chunk``, which imports ``models.<name>``: install it into the workers' environment
  (``pip install -e .`` from a checkout, or ``pip install .``), or put the repository root on
  the workers' ``PYTHONPATH`` (what these tests do);
* the same versions of the packages as the driver, numba, numpy, zarr, dask and distributed
  above all: the tasks and their arguments are pickled across, the numba kernels must give
  the same bits, and the store is written by both sides (the driver creates the template and
  marks the store complete, the workers write the chunks);
* a ``store.root`` that the driver and every worker can read and write under the same path or
  URL: a shared file system (a relative root is made absolute on the driver, so the workers
  need that same absolute path), or an fsspec URL (``s3://...``) with its fsspec backend and
  credentials installed on all of them. The workers write the chunks straight into the store;
  nothing but chunk indices goes back to the driver.

Every test starts its own scheduler and workers on free ports, each in its own session, and
kills their process groups at the end (the ``dask worker`` CLI is a nanny with a worker child).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.stages.transition.store import PROGRESS
from tests.conftest import ROOT

DASK = Path(sys.executable).with_name("dask")
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
TIMEOUT = 180  # seconds for one pipeline run on a loaded 2-core machine

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not DASK.exists(), reason=f"no dask CLI beside {sys.executable}"),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group of ``proc`` (started with ``start_new_session=True``)."""
    with suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)


def _spawn(args: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    with log.open("w") as out:
        return subprocess.Popen(args, cwd=cwd, env=ENV, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)


@contextmanager
def dask_cluster(tmp_path: Path, n_workers: int = 2) -> Iterator[tuple[str, list, object]]:
    """A ``dask scheduler`` and ``n_workers`` ``dask worker`` processes (one thread each);
    yields the address, the workers' Popen objects and a Client connected to the scheduler."""
    from distributed import Client

    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    client = None
    try:
        # --no-dashboard still serves /health and /metrics, by default on :8787: a free port
        procs.append(_spawn([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                             "--no-dashboard", "--dashboard-address", "127.0.0.1:0"],
                            tmp_path, tmp_path / "scheduler.log"))
        deadline = time.monotonic() + 60
        while True:  # the port accepts connections once the scheduler is up
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start within 60 s"
            with socket.socket() as s:
                s.settimeout(1)
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        workers = [_spawn([str(DASK), "worker", addr, "--nworkers", "1", "--nthreads", "1",
                           "--name", f"w{i}", "--no-dashboard", "--death-timeout", "60",
                           "--local-directory", str(tmp_path / f"dask-w{i}")],
                          tmp_path, tmp_path / f"worker{i}.log")
                   for i in range(n_workers)]
        procs += workers
        client = Client(addr, timeout="30s")
        client.wait_for_workers(n_workers, timeout=60)
        yield addr, workers, client
    finally:
        if client is not None:
            client.close()
        for proc in reversed(procs):  # workers first, then the scheduler
            _kill_group(proc)


def _pipeline(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


def _run(args: list[str], cwd: Path, timeout: float = TIMEOUT) -> tuple[int, str]:
    """Run a command in its own session; kill its whole group on a timeout (and after it, in
    case it left children). Returns the exit status and the combined stdout + stderr."""
    proc = subprocess.Popen(args, cwd=cwd, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        pytest.fail(f"{' '.join(args)} did not finish within {timeout} s")
    finally:
        _kill_group(proc)
    return proc.returncode, out


def _flags(store_root: Path) -> list[Path]:
    """Completion flags written so far (not zarr's temporary files of writes in flight)."""
    return [p for p in (store_root / "transition").glob(f"*.zarr/{PROGRESS}/c/*/*")
            if p.name.isdigit()]


def _stores(root: Path) -> dict[str, Path]:
    return {p.relative_to(root).as_posix(): p for p in sorted(root.glob("*/*.zarr"))}


def _arrays(group: zarr.Group) -> dict[str, zarr.Array]:
    return {name: obj for name, obj in group.members(max_depth=None)
            if isinstance(obj, zarr.Array)}


def assert_stores_identical(a_root: Path, b_root: Path) -> None:
    """Every store under both roots, matched by relative path (the names are content keys),
    holds the same arrays with the same dtype, shape and bits."""
    a_stores, b_stores = _stores(a_root), _stores(b_root)
    assert a_stores.keys() == b_stores.keys()
    stages = {rel.split("/")[0] for rel in a_stores}
    assert {"transition", "viable", "robust", "threshold"} <= stages, stages
    for rel, a_path in a_stores.items():
        a_group = zarr.open_group(a_path, mode="r")
        b_group = zarr.open_group(b_stores[rel], mode="r")
        assert a_group.attrs.get("complete") is True, rel
        assert b_group.attrs.get("complete") is True, rel
        a_arrays, b_arrays = _arrays(a_group), _arrays(b_group)
        assert a_arrays.keys() == b_arrays.keys(), rel
        expected = {"transition": {"next_state", "outcome", PROGRESS},
                    "viable": {"Q_N", "Q_V", "S_N", "S_V"}}.get(rel.split("/")[0], set())
        assert expected <= a_arrays.keys(), (rel, sorted(a_arrays))
        for name in a_arrays:
            a, b = a_arrays[name][...], b_arrays[name][...]
            where = f"{rel}/{name}"
            assert a.dtype == b.dtype, where
            assert a.shape == b.shape, where
            assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), where
            assert a.tobytes() == b.tobytes(), where  # bit for bit (NaN payloads, signed zeros)
        if rel.startswith("transition/"):
            assert a_arrays[PROGRESS][...].all(), rel


def _stage_line(log: str, stage: str) -> str:
    return next(ln for ln in log.splitlines() if f"stage {stage} " in ln)


def _write_chunks_per_worker(client) -> dict[str, int]:
    """How many write_chunk tasks each worker finished (its transition log)."""
    return client.run(lambda dask_worker: sum(
        1 for entry in dask_worker.state.log
        if str(entry[0]).startswith("write_chunk-") and entry[2] == "memory"))


SLIP = ["model=slip", "grid=120", "transition.chunk_points=2000"]  # 8 chunks


def test_existing_cluster_gives_the_same_stores_as_the_embedded_one(tmp_path):
    with dask_cluster(tmp_path) as (addr, _, client):
        rc, log = _run(_pipeline(*SLIP, f"cluster.address={addr}",
                                 f"store.root={tmp_path / 'cluster'}",
                                 f"hydra.run.dir={tmp_path / 'run1'}"), cwd=tmp_path)
        assert rc == 0, log
        assert f"dask: connected to {addr} (2 workers)" in log, log
        assert "embedded LocalCluster" not in log, log
        assert "8/8 chunks" in _stage_line(log, "transition"), log
        prefixes = client.run_on_scheduler(
            lambda dask_scheduler: list(dask_scheduler.task_prefixes))
        assert "write_chunk" in prefixes, prefixes
        per_worker = _write_chunks_per_worker(client)
        assert sum(per_worker.values()) >= 8, per_worker
        assert len(per_worker) == 2 and all(per_worker.values()), per_worker  # both computed

    rc, log = _run(_pipeline(*SLIP, f"store.root={tmp_path / 'local'}",
                             f"hydra.run.dir={tmp_path / 'run2'}"), cwd=tmp_path)
    assert rc == 0, log
    assert "embedded LocalCluster" in log, log
    assert_stores_identical(tmp_path / "cluster", tmp_path / "local")


NSLIP = ["model=nslip", "grid=600", "transition.chunk_points=2000"]  # 256 chunks, ~10 s


@pytest.mark.soak  # fault injection, about a minute: pytest -m soak (not in CI)
def test_a_worker_killed_mid_stage_is_replaced_and_the_result_is_identical(tmp_path):
    root = tmp_path / "cluster"
    with dask_cluster(tmp_path) as (addr, workers, client):
        args = _pipeline(*NSLIP, f"cluster.address={addr}", f"store.root={root}",
                         f"hydra.run.dir={tmp_path / 'run1'}")
        log_path = tmp_path / "driver.log"
        driver = _spawn(args, tmp_path, log_path)
        try:
            deadline = time.monotonic() + TIMEOUT
            while len(_flags(root)) < 10:
                assert driver.poll() is None, log_path.read_text()
                assert time.monotonic() < deadline, "no chunk completed in time"
                time.sleep(0.02)
            victim = workers[0]
            os.killpg(victim.pid, signal.SIGKILL)  # the nanny and its worker process
            done_at_kill = len(_flags(root))
            victim.wait(timeout=30)
            rc = driver.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the run did not finish within {TIMEOUT} s:\n{log_path.read_text()}")
        finally:
            _kill_group(driver)
        log = log_path.read_text()
        assert rc == 0, log
        assert f"dask: connected to {addr} (2 workers)" in log, log
        assert "embedded LocalCluster" not in log, log
        assert "256/256 chunks" in _stage_line(log, "transition"), log
        assert done_at_kill < 256, "the transition stage ended before the kill"
        deadline = time.monotonic() + 30
        while len(client.scheduler_info()["workers"]) != 1:  # the lost worker is gone
            assert time.monotonic() < deadline, client.scheduler_info()["workers"]
            time.sleep(0.1)
        (survivor,) = _write_chunks_per_worker(client).values()
        assert survivor > 0

    rc, log = _run(_pipeline(*NSLIP, f"store.root={tmp_path / 'local'}",
                             f"hydra.run.dir={tmp_path / 'run2'}"), cwd=tmp_path)
    assert rc == 0, log
    # A task killed mid-write leaves at most zarr's temporary ``*.partial`` file (chunks are
    # written to a temporary file and renamed); the rescheduled task rewrites the whole chunk.
    assert_stores_identical(root, tmp_path / "local")


def test_the_embedded_dashboard_listens_on_this_machine_only():
    """``dashboard_address=":0"`` (distributed's usual) serves every interface; the default
    keeps it on the loopback, and the key can open it."""
    from pipeline.config.schema import ClusterConfig
    from pipeline.execution.cluster import dask_client

    def bound(cfg: ClusterConfig) -> set[str]:
        with dask_client(cfg) as client:
            server = client.cluster.scheduler.http_server
            return {sock.getsockname()[0] for sock in server._sockets.values()}

    assert bound(ClusterConfig(n_workers=1, processes=False)) == {"127.0.0.1"}
    assert bound(ClusterConfig(n_workers=1, processes=False, dashboard_address=":0")) == {
        "0.0.0.0"}


@pytest.mark.parametrize("processes", [False, True])
def test_the_dashboard_link_in_the_log_answers(processes, caplog):
    """The link the run logs is where the dashboard listens (for threads Dask's own link
    named the host's address, where nothing listens)."""
    import logging
    import re
    import urllib.request

    from pipeline.config.schema import ClusterConfig
    from pipeline.execution.cluster import dask_client

    cfg = ClusterConfig(n_workers=1, processes=processes)
    with caplog.at_level(logging.INFO, logger="pipeline.execution.cluster"), \
            dask_client(cfg):
        said = [r.getMessage() for r in caplog.records if "dashboard" in r.getMessage()]
        assert len(said) == 1, said
        link = re.search(r"dashboard (\S+)", said[0]).group(1)
        assert link.startswith("http://127.0.0.1:"), link
        with urllib.request.urlopen(link.replace("/status", "/health"), timeout=10) as page:
            assert page.read() == b"ok"


def test_the_jobs_of_a_multirun_share_one_embedded_cluster(tmp_path):
    """Hydra runs a multirun's jobs one after another in one process: the first job that
    computes starts the embedded cluster, the next reuse it (was: one LocalCluster per job,
    seconds of start-up each)."""
    from tests.conftest import run_cli

    r = run_cli("-m", "model=slip", "grid=20", "model.energy=1800,1900,2000",
                f"store.root={tmp_path / 'cache'}", f"hydra.sweep.dir={tmp_path / 'multi'}",
                "robust.eta_deg=[0]", "cluster.processes=false", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    assert log.count("dask: embedded LocalCluster") == 1, log
    assert log.count("dask: the cluster of the previous job") == 2, log
    assert not [ln for ln in log.splitlines() if "[distributed." in ln], "Dask's INFO leaks"
    reports = sorted((tmp_path / "multi").glob("*/report.json"))
    assert len(reports) == 3  # and every job computed its own stores on it
    assert log.count("stage transition [slip]: computed") == 3, log
    again = run_cli("-m", "model=slip", "grid=20", "model.energy=1800,1900,2000",
                    f"store.root={tmp_path / 'cache'}", f"hydra.sweep.dir={tmp_path / 'again'}",
                    "robust.eta_deg=[0]", "cluster.processes=false", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    text = again.stdout + again.stderr
    assert text.count("stage transition [slip]: reused") == 3, text  # one cache for all jobs
    assert "]: computed" not in text, text


def _axis_length(i: int, state_values: list) -> int:
    return i + sum(len(v) for v in state_values)


@pytest.mark.parametrize("processes", [False, True])
def test_large_block_arguments_reach_every_map(processes):
    """Two maps over blocks with the same large keyword argument (a 16000-node state axis,
    as the set stages pass it at a 16000^2 grid): client.map alone keyed such an argument by
    its name, and the second map's tasks collided with the first's in the scheduler."""
    from distributed import Client, LocalCluster

    from pipeline.execution.map_blocks import LARGE_ARGUMENT, DaskExecutor

    values = [np.linspace(0.0, 1.0, 16000)]
    assert values[0].nbytes > LARGE_ARGUMENT
    with LocalCluster(n_workers=2, processes=processes,
                      dashboard_address="127.0.0.1:0") as cluster, \
            Client(cluster) as client:
        ex = DaskExecutor(client)
        first = ex.map(_axis_length, [1, 2, 3], state_values=values)
        second = ex.map(_axis_length, [4, 5], state_values=values)
        assert ex.gather(first) == [16001, 16002, 16003]
        assert ex.gather(second) == [16004, 16005]


def _first_plus(i: int, values: np.ndarray) -> float:
    return i + float(values[0])


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Sending large graph:UserWarning")  # the 40 MB argument
@pytest.mark.parametrize("moment", [0.2, 0.4, 0.6, 0.8])
def test_a_large_argument_survives_a_worker_killed_while_it_is_sent(moment):
    """A large block argument reaches the workers while one of them is SIGKILLed (a cancelled
    batch job, an OOM kill), at a fraction ``moment`` of the time the same map takes
    undisturbed: the map still answers, right. Sent by a broadcast scatter, the broadcast
    raised CommClosedError or waited for the dead worker for good. A cluster per kill: a
    nanny whose worker is killed again and again may give up on it."""
    import threading

    from distributed import Client, LocalCluster

    from pipeline.execution.map_blocks import DaskExecutor

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        client.wait_for_workers(2, timeout=60)
        ex = DaskExecutor(client)
        assert ex.gather(ex.map(_first_plus, range(3), values=np.zeros(1))) == [0, 1, 2]
        t0 = time.perf_counter()
        assert ex.gather(ex.map(_first_plus, range(4), values=np.ones(5_000_000))) == \
            [1, 2, 3, 4]  # 40 MB
        took = time.perf_counter() - t0
        values = np.full(5_000_000, 2.0)
        pid = list(client.run(os.getpid).values())[0]
        killer = threading.Timer(moment * took, os.kill, (pid, signal.SIGKILL))
        answers: list = []

        def run() -> None:
            try:
                answers.append(ex.gather(ex.map(_first_plus, range(4), values=values)))
            except Exception as error:  # noqa: BLE001 - the test reports any
                answers.append(error)

        mapper = threading.Thread(target=run, daemon=True)
        killer.start()
        mapper.start()
        mapper.join(60)
        killer.join()
        assert answers == [[2, 3, 4, 5]], answers or "no answer in 60 s"


def test_a_failing_thread_pool_does_not_wait_for_its_other_threads():
    """The driver's stage threads (robust modes, the bifurcation) wait on Dask futures: a
    failure or Ctrl-C in one must not hang on the others; a normal exit waits for all."""
    import threading
    import time

    from pipeline.execution.threads import thread_pool

    release, started = threading.Event(), threading.Event()

    def blocked():
        started.set()
        release.wait(30)
        return "done"

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt), thread_pool(2) as pool:
        running = pool.submit(blocked)
        queued = [pool.submit(blocked) for _ in range(3)]  # two threads: these wait
        started.wait(5)
        raise KeyboardInterrupt
    assert time.perf_counter() - t0 < 5 and not running.done()
    assert sum(f.cancelled() for f in queued) >= 2  # not started: cancelled
    release.set()
    assert running.result(5) == "done"
    with thread_pool(2) as pool:
        slow = pool.submit(time.sleep, 0.3)
    assert slow.done()


def test_the_lazy_client_cannot_be_opened_after_its_run():
    """A driver thread a failed run left behind must not start a cluster nobody closes."""
    from pipeline.config.schema import ClusterConfig
    from pipeline.execution.cluster import lazy_client

    with lazy_client(ClusterConfig(processes=False, n_workers=1)) as get:
        pass  # nothing asked for it: no cluster started
    with pytest.raises(RuntimeError, match="closed"):
        get()


def test_closing_the_embedded_cluster_with_a_busy_worker_prints_no_warning(caplog):
    """A worker still in a task when the run ends is killed by its nanny after 4 s: no
    "still alive ... killing" warning after the run's report (the results are in)."""
    import logging
    import time

    from pipeline.config.schema import ClusterConfig
    from pipeline.execution.cluster import dask_client

    with caplog.at_level(logging.WARNING, logger="distributed"):
        with dask_client(ClusterConfig(n_workers=1)) as client:
            busy = client.submit(time.sleep, 30, pure=False)
            deadline = time.monotonic() + 20
            while not client.processing().get(next(iter(client.processing()), ""), []) \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            del busy
    said = [r.getMessage() for r in caplog.records if "still alive" in r.getMessage()]
    assert not said, said


def test_a_chunk_task_beyond_a_workers_memory_is_refused_before_it_runs(make_cfg, tmp_path):
    """One chunk of the whole grid, estimated at twice this machine's memory: refused with
    one line naming transition.chunk_points, the estimate and what a worker thread has."""
    import math

    import psutil

    from pipeline.config.errors import ConfigError
    from pipeline.run import run

    points = 2 * psutil.virtual_memory().total / 41  # SLIP: 41 bytes a point
    n = math.ceil(math.sqrt(points))
    cfg = make_cfg("model=slip", f"grid={n}", f"transition.chunk_points={n * n}",
                   "transition.refine=0", "robust.eta_deg=[2.5]", "bifurcation.enabled=false")
    with pytest.raises(ConfigError) as caught:
        run(cfg, out_dir=tmp_path / "run")
    said = str(caught.value)
    assert said.startswith("transition.chunk_points: a transition chunk task needs about ") \
        and "a worker thread has" in said and "\n" not in said, said


def test_the_stuck_task_watch_outlives_a_worker_that_leaves_mid_poll():
    """The watch asks every worker what it runs; a worker ending while it is asked (a
    cancelled batch job, a killed process) is not an error of the run: its tasks go
    elsewhere. Polled without pause, the poll met a leaving worker in 5 tries of 5."""
    import threading

    from distributed import Client, LocalCluster

    from pipeline.execution.fan_out import _Watch

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)
        watch, errors, stop = _Watch(client, 0.01), [], threading.Event()

        def poll() -> None:
            while not stop.is_set():
                try:
                    watch.checked = 0.0
                    watch.stuck()
                except Exception as error:  # noqa: BLE001 - the test reports any
                    errors.append(error)
                    return

        poller = threading.Thread(target=poll)
        poller.start()
        time.sleep(0.3)
        os.kill(next(iter(pids.values())), signal.SIGTERM)
        time.sleep(1.5)
        stop.set()
        poller.join()
        assert not errors, errors
        assert poller.is_alive() is False and len(client.run(os.getpid)) >= 1


def test_the_default_is_threads_for_a_small_run_and_processes_beyond(make_cfg):
    """cluster.processes: null decides by the run's grid points (every distinct map it
    plans); an optimization, of unknown size, and an explicit choice keep processes or
    threads as asked."""
    from pipeline.config.schema import ClusterConfig
    from pipeline.engine.plan import resolve_plan
    from pipeline.execution.cluster import THREADS_UP_TO_POINTS, workers_for

    auto = ClusterConfig()
    assert auto.processes is None
    assert workers_for(auto, 2500).processes is False
    assert workers_for(auto, THREADS_UP_TO_POINTS).processes is False
    assert workers_for(auto, THREADS_UP_TO_POINTS + 1).processes is True
    assert workers_for(auto, None).processes is True
    assert workers_for(ClusterConfig(processes=True), 10).processes is True
    assert workers_for(ClusterConfig(processes=False), 10**9).processes is False
    assert resolve_plan(make_cfg("model=slip", "grid=40")).grid_points() == 1600
    paper = resolve_plan(make_cfg("+experiment=paper", "grid=40"))
    maps = {repr((s.model, s.axes, s.params)): s for s in paper.all}
    assert len(maps) > 1 and paper.grid_points() == 1600 * len(maps)
