"""cluster=slurm against a real Slurm (a single-node cluster on this machine, started by
``.ci/slurm-up``; CI sets REQUIRE_SLURM=1, elsewhere these tests skip without one): worker
batch jobs give the embedded cluster's stores bit for bit, also when a worker job is
cancelled mid-run; a job the scheduler refuses or never starts ends the run in one line; a
dry run prints the job script and submits nothing; a multirun's jobs as batch jobs through
Hydra's submitit launcher."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zarr

from pipeline.config.schema import ClusterConfig, ConfigError
from pipeline.engine.checks import check_batch
from pipeline.stores import cache
from tests.conftest import ROOT, run_cli
from tests.test_faults import _normalized, _stores

#: 64 chunks of NSLIP (tests.test_faults.ARGS without the embedded cluster's worker count)
ARGS = ["model=nslip", "grid=80", "transition.chunk_points=100", "robust.eta_deg=[2.5,5]",
        "figures.dpi=40"]
JOBS = ["cluster=slurm", "cluster.cores=1", "cluster.minimum_jobs=2", "cluster.maximum_jobs=2",
        "cluster.memory=2GB", "cluster.walltime=00:10:00"]


def _slurm_conf() -> str | None:
    conf = os.environ.get("SLURM_CONF")
    if not conf or shutil.which("sinfo") is None:
        return None
    done = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True,
                          timeout=20)
    return conf if done.returncode == 0 and done.stdout.strip() else None


@pytest.fixture(scope="module")
def slurm() -> str:
    conf = _slurm_conf()
    if conf is None:
        if os.environ.get("REQUIRE_SLURM"):
            pytest.fail("REQUIRE_SLURM is set but no Slurm answers (run .ci/slurm-up)")
        pytest.skip("no Slurm on this machine (.ci/slurm-up starts one)")
    return conf


def _queue() -> list[str]:
    done = subprocess.run(["squeue", "-h", "-o", "%i %T %j"], capture_output=True, text=True,
                          timeout=20)
    return [ln for ln in done.stdout.splitlines() if ln.strip()]


def _wait_queue_empty(timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while _queue():
        assert time.monotonic() < deadline, f"jobs left in the queue: {_queue()}"
        time.sleep(0.5)


@pytest.fixture(scope="module")
def embedded(tmp_path_factory) -> Path:
    """The stores of an embedded-cluster run of ARGS."""
    base = tmp_path_factory.mktemp("embedded")
    done = run_cli(*ARGS, f"store.root={base / 'cache'}", f"hydra.run.dir={base / 'run'}",
                   cwd=base)
    assert done.returncode == 0, done.stderr[-3000:]
    return base / "cache"


def _without_cluster(attrs) -> dict:
    """A store's attributes without the provenance of where it was computed."""
    out = dict(attrs)
    if isinstance(out.get("config"), dict):
        out["config"] = {k: v for k, v in out["config"].items() if k not in ("cluster", "force")}
    return out


def _assert_same_stores(root: Path, reference: Path) -> None:
    """Every store of the reference, with every array bit for bit and the same attributes
    (up to the root and the cluster it ran on)."""
    got, want = _stores(root), _stores(reference)
    assert sorted(got) == sorted(want)
    for rel in got:
        a = zarr.open_group(str(got[rel]), mode="r")
        b = zarr.open_group(str(want[rel]), mode="r")
        assert (_normalized(_without_cluster(a.attrs), root)
                == _normalized(_without_cluster(b.attrs), reference)), rel
        names = [n for n, _ in cache.all_arrays(a)]
        assert names == [n for n, _ in cache.all_arrays(b)], rel
        for name in names:
            x, y = a[name][...], b[name][...]
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f"{rel}/{name}"


@pytest.mark.slow
def test_two_worker_jobs_give_the_embedded_clusters_stores(slurm, embedded, tmp_path):
    logs = tmp_path / "jobs"
    done = run_cli(*ARGS, *JOBS, f"cluster.log_directory={logs}",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "dask: slurm jobs (2-2 of 1 cores each)" in done.stderr + done.stdout
    _assert_same_stores(tmp_path / "cache", embedded)
    assert len(list(logs.glob("*.err"))) == 2  # two worker jobs ran
    _wait_queue_empty()  # and none is left behind


@pytest.mark.slow
def test_a_worker_job_cancelled_mid_run_is_replaced_and_the_stores_are_the_same(
        slurm, embedded, tmp_path):
    logs = tmp_path / "jobs"
    cancelled: list[str] = []

    def cancel_one() -> None:  # once both worker jobs run and the first chunks are in
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            running = [ln.split()[0] for ln in _queue() if " RUNNING " in ln]
            chunks = list((tmp_path / "cache").glob("transition/*.zarr/outcome/c/*"))
            if len(running) == 2 and chunks:
                subprocess.run(["scancel", running[0]], check=True, timeout=20)
                cancelled.append(running[0])
                return
            time.sleep(0.1)

    killer = threading.Thread(target=cancel_one)
    killer.start()
    done = run_cli(*ARGS, *JOBS, f"cluster.log_directory={logs}",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                   cwd=tmp_path)
    killer.join()
    assert done.returncode == 0, done.stderr[-3000:]
    assert cancelled, "no worker job was running with chunks written"
    _assert_same_stores(tmp_path / "cache", embedded)
    assert len(list(logs.glob("*.err"))) >= 3  # the cancelled job was replaced
    _wait_queue_empty()


@pytest.mark.slow
def test_a_job_the_scheduler_refuses_or_never_starts_ends_the_run_in_one_line(slurm, tmp_path):
    refused = run_cli("model=slip", "grid=12", "cluster=slurm", "cluster.queue=no_such_queue",
                      f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'a'}",
                      cwd=tmp_path, timeout=120)
    assert refused.returncode == 2
    error = refused.stderr.strip().splitlines()
    assert len(error) == 1 and error[0].startswith("error: cluster=slurm: the scheduler "
                                                   "refuses the worker job"), refused.stderr
    assert "partition" in error[0].lower()
    t0 = time.monotonic()
    pending = run_cli("model=slip", "grid=12", "cluster=slurm", "cluster.start_timeout_s=5",
                      "cluster.job_extra_directives=['--begin=now+1hour']",
                      f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'b'}",
                      cwd=tmp_path, timeout=120)
    assert pending.returncode == 2
    error = pending.stderr.strip().splitlines()
    assert len(error) == 1, pending.stderr
    assert "no worker job running after 5 s (cluster.start_timeout_s)" in error[0]
    assert "PENDING (BeginTime)" in error[0]
    assert time.monotonic() - t0 < 60
    _wait_queue_empty()  # the pending job is cancelled with the cluster


@pytest.mark.slow
def test_a_dry_run_prints_the_job_script_and_submits_nothing(slurm, tmp_path):
    before = _queue()
    done = run_cli("cluster=slurm", "cluster.dry_run=true", "cluster.queue=debug",
                   "cluster.account=lab", "cluster.cores=2", "cluster.memory=3GB",
                   "cluster.walltime=00:30:00", "cluster.job_extra_directives=['--qos=short']",
                   cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    script = done.stdout
    for line in ("#SBATCH -p debug", "#SBATCH -A lab", "#SBATCH --cpus-per-task=2",
                 "#SBATCH -t 00:30:00", "#SBATCH --qos=short"):
        assert line in script, script
    assert f"{sys.executable} -m distributed.cli.dask_worker" in script
    assert _queue() == before
    assert not list(tmp_path.rglob("*.zarr"))


@pytest.mark.slow
def test_a_multirun_as_batch_jobs_through_the_submitit_launcher(slurm, tmp_path):
    """Two jobs, each a Slurm job running an ordinary run; they share one cache."""
    cache = tmp_path / "cache"
    env_cache = {"VIABILITY_SWEEPS_CACHE": str(cache)}
    args = ["-m", "hydra/launcher=submitit_slurm", "model=slip", "grid=12,16",
            "hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1",
            "hydra.launcher.mem_gb=2", f"hydra.sweep.dir={tmp_path / 'multirun'}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true", **env_cache}
    done = subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    reports = sorted((tmp_path / "multirun").glob("*/report.json"))
    assert len(reports) == 2
    grids = {p.parent.name for p in reports}
    assert grids == {"0_grid=12,model=slip", "1_grid=16,model=slip"}
    assert len(list(cache.glob("transition/*.zarr"))) == 2  # in the shared cache
    logs = list((tmp_path / "multirun" / ".submitit").rglob("*_log.out"))
    assert len(logs) == 2  # each job ran as a batch job of its own
    _wait_queue_empty()


def test_the_batch_keys_are_checked_before_anything_is_submitted():
    def refused(**keys) -> str:
        with pytest.raises(ConfigError) as info:
            check_batch(ClusterConfig(**keys))
        return str(info.value)

    assert "cluster.kind: one of local, address, slurm, pbs, sge" in refused(kind="lsf")
    assert "cluster.walltime" in refused(kind="slurm", walltime="1h", dry_run=True)
    assert "cluster.cores" in refused(kind="pbs", cores=0, dry_run=True)
    assert "cluster.memory" in refused(kind="sge", memory="lots", dry_run=True)
    assert "minimum_jobs" in refused(kind="slurm", minimum_jobs=3, maximum_jobs=2,
                                     dry_run=True)
    assert "only for batch jobs" in refused(queue="short")  # the embedded cluster has none
    assert "cluster=address needs" in refused(kind="address")
    assert "not with cluster=slurm" in refused(kind="slurm", address="tcp://h:1",
                                               dry_run=True)
    assert "n_workers" in refused(kind="slurm", n_workers=2, dry_run=True)
    check_batch(ClusterConfig(kind="pbs", queue="batch", account="a", dry_run=True))
    if shutil.which("qsub") is None:  # a submission needs the scheduler's submit command
        assert "'qsub' is not on this machine's PATH" in refused(kind="pbs")
