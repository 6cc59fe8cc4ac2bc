"""Dask workers as batch jobs (``cluster=slurm``, ``pbs``, ``sge``) through dask-jobqueue: the
scheduler runs in this process, each job is one worker of ``cluster.cores`` threads, and the
jobs follow the run's tasks adaptively between ``minimum_jobs`` and ``maximum_jobs`` (a job
that is killed or preempted is replaced; its tasks run again elsewhere, and since a task
writes only its own region of a store, the stores are the same as an uninterrupted run's).
"""

from __future__ import annotations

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
    """The script each worker job would be submitted with (nothing is submitted)."""
    cluster = job_cluster(cfg)
    try:
        return cluster.job_script()
    finally:
        cluster.close()


def refusal(cfg: ClusterConfig, script: str) -> str | None:
    """Slurm's verdict on the job script without submitting it (``sbatch --test-only``): why
    it would be refused (a bad account or partition), or None. Other schedulers: None."""
    if cfg.kind != "slurm" or shutil.which("sbatch") is None:
        return None
    with tempfile.NamedTemporaryFile("w", suffix=".sh") as f:
        f.write(script)
        f.flush()
        done = subprocess.run(["sbatch", "--test-only", f.name], capture_output=True,
                              text=True, timeout=60)
    if done.returncode == 0:
        return None
    lines = [ln.strip() for ln in (done.stderr or done.stdout).splitlines() if ln.strip()]
    return lines[-1] if lines else f"sbatch exited with {done.returncode}"


@contextmanager
def batch_client(cfg: ClusterConfig) -> Iterator[Client]:
    """A client of a dask-jobqueue cluster whose jobs follow the load adaptively; returned
    once the first worker job runs (or a one-line error after ``start_timeout_s``)."""
    from distributed import Client

    cluster = job_cluster(cfg)
    try:
        refused = refusal(cfg, cluster.job_script())
        if refused is not None:
            raise ConfigError(f"cluster={cfg.kind}: the scheduler refuses the worker job "
                              f"({refused})")
        cluster.adapt(minimum_jobs=max(cfg.minimum_jobs, 1), maximum_jobs=cfg.maximum_jobs)
        replacing = _replace_lost_jobs(cluster)
        client = Client(cluster)
        try:
            wait_for_first_worker(client, cluster, cfg)
            log.info("dask: %s jobs (%d-%d of %d cores each); dashboard %s", cfg.kind,
                     cfg.minimum_jobs, cfg.maximum_jobs, cfg.cores, client.dashboard_link)
            if cfg.minimum_jobs == 0:
                cluster.adapt(minimum_jobs=0, maximum_jobs=cfg.maximum_jobs)
            yield client
        finally:
            client.close()
            cluster.loop.add_callback(replacing.stop)
    finally:
        cluster.close()


def _replace_lost_jobs(cluster: JobQueueCluster) -> Any:
    """Forget, every second, a worker job whose worker joined and left the scheduler (a job
    cancelled, preempted or past its walltime): the adaptive target then submits another.
    Without it the lost job stays in the cluster's plan and is never replaced."""
    from tornado.ioloop import PeriodicCallback

    seen: set[str] = set()

    def forget() -> None:
        live = {w.get("name") for w in cluster.scheduler_info.get("workers", {}).values()}
        seen.update(live)
        for name in [n for n in cluster.worker_spec if n in seen and n not in live]:
            cluster.worker_spec.pop(name, None)
            cluster.workers.pop(name, None)
            seen.discard(name)
            log.warning("dask: worker job %s is gone (cancelled, preempted or out of time); "
                        "its tasks run elsewhere and another job is submitted", name)

    callback = PeriodicCallback(forget, 1000)
    cluster.loop.add_callback(callback.start)
    return callback


def wait_for_first_worker(client: Client, cluster: JobQueueCluster, cfg: ClusterConfig) -> None:
    """Until one worker has joined; after ``cfg.start_timeout_s`` a one-line error with what
    the queue says of the jobs (e.g. PENDING (Resources))."""
    deadline = time.monotonic() + cfg.start_timeout_s
    while time.monotonic() < deadline:
        if client.scheduler_info().get("workers"):
            return
        time.sleep(POLL_S)
    states = job_states(cfg.kind, [j.job_id for j in cluster.workers.values()
                                   if getattr(j, "job_id", None)])
    said = f"; the queue says: {states}" if states else "; no job was accepted"
    raise ConfigError(f"cluster={cfg.kind}: no worker job running after "
                      f"{cfg.start_timeout_s:g} s (cluster.start_timeout_s){said}")


def job_states(kind: str, job_ids: list[str]) -> str:
    """The queue's state of these jobs, e.g. "123 PENDING (Resources)" (Slurm), else ""."""
    if kind != "slurm" or not job_ids or shutil.which("squeue") is None:
        return ""
    done = subprocess.run(["squeue", "-h", "-j", ",".join(job_ids), "-o", "%i %T (%r)"],
                          capture_output=True, text=True, timeout=30)
    return "; ".join(ln.strip() for ln in done.stdout.splitlines() if ln.strip())
