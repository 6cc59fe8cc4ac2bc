"""Dask workers as batch jobs (``cluster=slurm``, ``pbs``, ``sge``) through dask-jobqueue: the
scheduler runs in this process, each job is one worker of ``cluster.cores`` threads, and the
jobs follow the run's tasks adaptively between ``minimum_jobs`` and ``maximum_jobs`` (a job
that is killed or preempted is replaced; its tasks run again elsewhere, and since a task
writes only its own region of a store, the stores are the same as an uninterrupted run's).
"""

from __future__ import annotations

import _thread
import contextlib
import logging
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from pipeline.config.schema import ClusterConfig, ConfigError

if TYPE_CHECKING:
    from dask_jobqueue.core import JobQueueCluster
    from distributed import Client

log = logging.getLogger(__name__)

CLUSTERS = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster"}
SUBMIT = {"slurm": "sbatch", "pbs": "qsub", "sge": "qsub"}  #: the submit command, checked
JOB_NAME = "viability-worker"
POLL_S = 1.0
SCHEDULER_TIMEOUT_S = 60.0  #: sbatch --test-only and squeue: no answer within this is none
LOST_AFTER_S = 3.0  #: a worker absent this long is lost (its job is cancelled and replaced)

#: why a run's batch cluster ended it (read by the command line for its one-line error)
ABORTED: list[str] = []


def job_arguments(cfg: ClusterConfig) -> dict[str, Any]:
    """The dask-jobqueue arguments of ``cfg`` (one worker process per job)."""
    args: dict[str, Any] = {
        "cores": cfg.cores, "memory": cfg.memory, "processes": 1, "walltime": cfg.walltime,
        "queue": cfg.queue, "job_extra_directives": list(cfg.job_extra_directives),
        "job_script_prologue": list(cfg.job_script_prologue), "interface": cfg.interface,
        "log_directory": cfg.log_directory, "python": cfg.python or sys.executable,
        "job_name": JOB_NAME, "silence_logs": "error",
        "scheduler_options": {"dashboard_address": cfg.dashboard_address},
    }
    if cfg.account is not None:  # SGE calls it the project
        args["project" if cfg.kind == "sge" else "account"] = cfg.account
    return args


def job_cluster(cfg: ClusterConfig) -> JobQueueCluster:
    """A dask-jobqueue cluster for ``cfg`` with no job submitted yet."""
    import dask_jobqueue

    return getattr(dask_jobqueue, CLUSTERS[cfg.kind])(**job_arguments(cfg))


def job_script(cfg: ClusterConfig) -> str:
    """The script each worker job would be submitted with (nothing is submitted; the
    scheduler started for the script's address starts and stops quietly)."""
    # their imports create and set their loggers: first, then quiet (dask_jobqueue.pbs
    # says at INFO that it chose the resource specification)
    import dask_jobqueue  # noqa: F401
    import distributed  # noqa: F401

    loggers = [logging.getLogger(n) for n in list(logging.root.manager.loggerDict)
               if n.split(".")[0] in ("distributed", "dask_jobqueue")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    cluster = job_cluster(cfg)
    try:
        return cluster.job_script()
    finally:
        cluster.close()
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _job_ids(cluster: JobQueueCluster) -> list[str]:
    """The scheduler's ids of the jobs submitted so far."""
    return [j.job_id for j in cluster.workers.values() if getattr(j, "job_id", None)]


def refusal(cfg: ClusterConfig, script: str) -> str | None:
    """Slurm's verdict on the job script without submitting it (``sbatch --test-only``): why
    it would be refused (a bad account or partition), or None. Other schedulers: None."""
    if cfg.kind != "slurm" or shutil.which("sbatch") is None:
        return None
    with tempfile.NamedTemporaryFile("w", suffix=".sh") as f:
        f.write(script)
        f.flush()
        try:
            done = subprocess.run(["sbatch", "--test-only", f.name], capture_output=True,
                                  text=True, timeout=SCHEDULER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("dask: sbatch --test-only did not answer within %g s; submitting "
                        "without the test", SCHEDULER_TIMEOUT_S)
            return None
    if done.returncode == 0:
        return None
    lines = [ln.strip() for ln in (done.stderr or done.stdout).splitlines() if ln.strip()]
    return lines[-1] if lines else f"sbatch exited with {done.returncode}"


@contextmanager
def batch_client(cfg: ClusterConfig) -> Iterator[Client]:
    """A client of a dask-jobqueue cluster whose jobs follow the load adaptively; returned
    once the first worker job runs (or a one-line error after ``start_timeout_s``). While
    the run computes, lost jobs are replaced, and a run left with no worker for
    ``start_timeout_s`` (its jobs lost and the new ones never starting) is ended."""
    from distributed import Client

    cluster = job_cluster(cfg)
    try:
        refused = refusal(cfg, cluster.job_script())
        if refused is not None:
            raise ConfigError(f"cluster={cfg.kind}: the scheduler refuses the worker job "
                              f"({refused})")
        cluster.adapt(minimum_jobs=max(cfg.minimum_jobs, 1), maximum_jobs=cfg.maximum_jobs)
        watch = _Watch(cluster, cfg)
        client = Client(cluster)
        try:
            wait_for_first_worker(client, cluster, cfg)
            log.info("dask: %s jobs (%d-%d of %d cores each); dashboard %s", cfg.kind,
                     cfg.minimum_jobs, cfg.maximum_jobs, cfg.cores, client.dashboard_link)
            if cfg.minimum_jobs == 0:
                cluster.adapt(minimum_jobs=0, maximum_jobs=cfg.maximum_jobs)
            watch.start()
            yield client
        finally:
            watch.stop()
            client.close()
    finally:
        cluster.close()


class _Watch:
    """Every second on the cluster's loop: a worker job whose worker joined and has been gone
    for ``LOST_AFTER_S`` (cancelled, preempted, out of walltime) is dropped from the cluster's
    plan, so that the cluster cancels what is left of it and the adaptive target submits
    another (dask-jobqueue alone keeps a lost job in its plan for ever); and a run with no
    worker for ``cfg.start_timeout_s`` while tasks wait is ended with one line."""

    def __init__(self, cluster: JobQueueCluster, cfg: ClusterConfig) -> None:
        from tornado.ioloop import PeriodicCallback

        self.cluster, self.cfg = cluster, cfg
        self.seen: set[str] = set()
        self.gone: dict[str, float] = {}
        self.no_worker_since: float | None = None
        self.callback = PeriodicCallback(self._check, 1000)

    def start(self) -> None:
        self.cluster.loop.add_callback(self.callback.start)

    def stop(self) -> None:
        with contextlib.suppress(RuntimeError):  # a loop closed already (at exit)
            self.cluster.loop.add_callback(self.callback.stop)

    def _check(self) -> None:
        now = time.monotonic()
        live = {w.get("name") for w in self.cluster.scheduler_info.get("workers", {}).values()}
        self.seen.update(live)
        for name in live:
            self.gone.pop(name, None)
        for name in [n for n in self.cluster.worker_spec if n in self.seen and n not in live]:
            if now - self.gone.setdefault(name, now) < LOST_AFTER_S:
                continue
            self.cluster.worker_spec.pop(name, None)  # the cluster closes (cancels) the job
            self.gone.pop(name, None)
            self.seen.discard(name)
            log.warning("dask: worker job %s is gone (cancelled, preempted or out of time); "
                        "its tasks run elsewhere and another job is submitted", name)
        if live:
            self.no_worker_since = None
        elif self.no_worker_since is None:
            self.no_worker_since = now
        elif now - self.no_worker_since > self.cfg.start_timeout_s and not ABORTED:
            ABORTED.append(f"cluster={self.cfg.kind}: no worker job running for "
                           f"{self.cfg.start_timeout_s:g} s (cluster.start_timeout_s) while "
                           f"the run waits{_queue_words(self.cfg.kind, self.cluster)}")
            _thread.interrupt_main()  # the driver unwinds as on Ctrl-C, with this reason


def _queue_words(kind: str, cluster: JobQueueCluster) -> str:
    states = job_states(kind, _job_ids(cluster))
    return f"; the queue says: {states}" if states else "; no job is in the queue"


def wait_for_first_worker(client: Client, cluster: JobQueueCluster, cfg: ClusterConfig) -> None:
    """Until one worker has joined; after ``cfg.start_timeout_s``, or as soon as every
    submitted job has left the queue without a worker joining (a job that fails at its
    start: a wrong ``cluster.python``, a failing prologue), a one-line error with what the
    queue says of the jobs (e.g. PENDING (Resources))."""
    deadline = time.monotonic() + cfg.start_timeout_s
    next_look = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if client.scheduler_info().get("workers"):
            return
        if cfg.kind == "slurm" and time.monotonic() > next_look:
            next_look = time.monotonic() + 5.0
            ids = _job_ids(cluster)
            if ids and job_states(cfg.kind, ids) == "" and not client.scheduler_info().get(
                    "workers"):
                where = cfg.log_directory or "the working directory"
                raise ConfigError(f"cluster={cfg.kind}: the worker jobs ended without a worker "
                                  f"joining (their output: {where}, slurm-<job id>.out)")
        time.sleep(POLL_S)
    raise ConfigError(f"cluster={cfg.kind}: no worker job running after "
                      f"{cfg.start_timeout_s:g} s (cluster.start_timeout_s)"
                      f"{_queue_words(cfg.kind, cluster)}")


def job_states(kind: str, job_ids: list[str]) -> str:
    """The queue's state of these jobs, e.g. "123 PENDING (Resources)" (Slurm), else ""."""
    if kind != "slurm" or not job_ids or shutil.which("squeue") is None:
        return ""
    try:
        done = subprocess.run(["squeue", "-h", "-j", ",".join(job_ids), "-o", "%i %T (%r)"],
                              capture_output=True, text=True, timeout=SCHEDULER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return "squeue did not answer"
    return "; ".join(ln.strip() for ln in done.stdout.splitlines() if ln.strip())
