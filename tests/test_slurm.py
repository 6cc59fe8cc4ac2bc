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
#: 41 chunks of the monoped of about half a second each: a cancelled job loses work in
#: progress, and what is left on the other job (about 15 s) outlasts the replacement of the
#: job (3 s and its start: a 20^4 map, about 8 s left, ended first in one run of several)
SLOW = ["model=monoped", "grid=24", "transition.chunk_points=8192", "figures.dpi=30"]


def jobs(tag: str) -> list[str]:
    """Two worker jobs of one core, tagged (their comment) as this test's: the tests run
    side by side on one Slurm and look at their own jobs only."""
    return ["cluster=slurm", "cluster.cores=1", "cluster.minimum_jobs=2",
            "cluster.maximum_jobs=2", "cluster.memory=2GB", "cluster.walltime=00:10:00",
            f"cluster.job_extra_directives=['--comment={tag}']"]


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


def _queue(tag: str) -> list[str]:
    """This test's jobs in the queue: "<id> <state>"."""
    done = subprocess.run(["squeue", "-h", "-o", "%i %T %k"], capture_output=True, text=True,
                          timeout=20)
    return [ln.rsplit(" ", 1)[0] for ln in done.stdout.splitlines()
            if ln.strip() and ln.split()[-1] == tag]


def _wait_queue_empty(tag: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while _queue(tag):
        assert time.monotonic() < deadline, f"jobs left in the queue: {_queue(tag)}"
        time.sleep(0.5)


def _embedded(base: Path, args: list[str]) -> Path:
    """The stores of an embedded-cluster run of ``args``."""
    done = run_cli(*args, f"store.root={base / 'cache'}", f"hydra.run.dir={base / 'run'}",
                   cwd=base)
    assert done.returncode == 0, done.stderr[-3000:]
    return base / "cache"


@pytest.fixture(scope="module")
def embedded(tmp_path_factory) -> Path:
    return _embedded(tmp_path_factory.mktemp("embedded"), ARGS)


@pytest.fixture(scope="module")
def embedded_slow(tmp_path_factory) -> Path:
    return _embedded(tmp_path_factory.mktemp("embedded_slow"), SLOW)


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
    logs, tag = tmp_path / "jobs", tmp_path.name
    done = run_cli(*ARGS, *jobs(tag), f"cluster.log_directory={logs}",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "dask: slurm jobs (2-2 of 1 cores each)" in done.stderr + done.stdout
    _assert_same_stores(tmp_path / "cache", embedded)
    assert len(list(logs.glob("*.err"))) == 2  # two worker jobs ran
    _wait_queue_empty(tag)  # and none is left behind


def _chunks(root: Path) -> int:
    return sum(1 for p in root.glob("transition/*.zarr/outcome/c/**/*") if p.is_file())


@pytest.mark.slow
def test_a_worker_job_cancelled_mid_run_is_replaced_and_the_stores_are_the_same(
        slurm, embedded_slow, tmp_path):
    logs, tag = tmp_path / "jobs", tmp_path.name
    total = _chunks(embedded_slow)
    cancelled: list[tuple[str, int]] = []

    def cancel_one() -> None:  # once both worker jobs run and a quarter at most is written
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            running = [ln.split()[0] for ln in _queue(tag) if ln.endswith(" RUNNING")]
            written = _chunks(tmp_path / "cache")
            if len(running) == 2 and 0 < written <= total // 4:
                subprocess.run(["scancel", running[0]], check=True, timeout=20)
                cancelled.append((running[0], written))
                return
            time.sleep(0.05)

    killer = threading.Thread(target=cancel_one)
    killer.start()
    done = run_cli(*SLOW, *jobs(tag), f"cluster.log_directory={logs}",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                   cwd=tmp_path)
    killer.join()
    assert done.returncode == 0, done.stderr[-3000:]
    assert cancelled, "no worker job was cancelled while the map was part written"
    assert 0 < cancelled[0][1] <= total // 4
    assert "is gone (cancelled, preempted or out of time)" in done.stdout + done.stderr
    _assert_same_stores(tmp_path / "cache", embedded_slow)
    assert len(list(logs.glob("*.err"))) >= 3  # the cancelled job was replaced
    _wait_queue_empty(tag)


@pytest.mark.slow
@pytest.mark.soak  # minutes: pytest -m soak
def test_worker_jobs_cancelled_again_and_again_at_random_moments(slurm, tmp_path_factory):
    """Three cancels at random moments of a larger monoped map (up to 3 worker jobs): every
    store bit for bit the embedded cluster's."""
    import random

    args = ["model=monoped", "grid=20", "transition.chunk_points=8192", "figures.dpi=30"]
    reference = _embedded(tmp_path_factory.mktemp("soak_embedded"), args)
    tmp_path = tmp_path_factory.mktemp("soak_slurm")
    tag, rng, cancelled = tmp_path.name, random.Random(31), []

    def cancel_at_random() -> None:
        for _ in range(3):
            time.sleep(rng.uniform(2.0, 8.0))
            running = [ln.split()[0] for ln in _queue(tag) if ln.endswith(" RUNNING")]
            if running:
                subprocess.run(["scancel", rng.choice(running)], timeout=20)
                cancelled.append(running)

    killer = threading.Thread(target=cancel_at_random)
    killer.start()
    done = run_cli(*args, *jobs(tag)[:3], "cluster.maximum_jobs=3", "cluster.memory=2GB",
                   "cluster.walltime=00:20:00",
                   f"cluster.job_extra_directives=['--comment={tag}']",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                   cwd=tmp_path, timeout=900)
    killer.join()
    assert done.returncode == 0, done.stderr[-3000:]
    assert cancelled
    _assert_same_stores(tmp_path / "cache", reference)
    _wait_queue_empty(tag)


@pytest.mark.slow
def test_a_job_the_scheduler_refuses_or_never_starts_ends_the_run_in_one_line(slurm, tmp_path):
    tag = tmp_path.name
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
                      f"cluster.job_extra_directives=['--begin=now+1hour','--comment={tag}']",
                      f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'b'}",
                      cwd=tmp_path, timeout=120)
    assert pending.returncode == 2
    error = pending.stderr.strip().splitlines()
    assert len(error) == 1, pending.stderr
    assert "no worker job running after 5 s (cluster.start_timeout_s)" in error[0]
    assert "PENDING (BeginTime)" in error[0]
    assert time.monotonic() - t0 < 60
    _wait_queue_empty(tag)  # the pending job is cancelled with the cluster
    t0 = time.monotonic()  # a job that fails at its start: said as soon as it has left
    broken = run_cli("model=slip", "grid=12", "cluster=slurm", "cluster.python=/bin/false",
                     f"cluster.log_directory={tmp_path / 'jobs'}",
                     f"cluster.job_extra_directives=['--comment={tag}']",
                     f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'c'}",
                     cwd=tmp_path, timeout=120)
    assert broken.returncode == 2
    error = broken.stderr.strip().splitlines()
    assert len(error) == 1 and "the worker jobs ended without a worker joining" in error[0]
    assert str(tmp_path / "jobs") in error[0]
    assert time.monotonic() - t0 < 60  # not the 600 s of cluster.start_timeout_s


@pytest.mark.slow
def test_a_dry_run_prints_the_job_script_and_submits_nothing(slurm, tmp_path):
    tag = tmp_path.name
    done = run_cli("cluster=slurm", "cluster.dry_run=true", "cluster.queue=debug",
                   "cluster.account=lab", "cluster.cores=2", "cluster.memory=3GB",
                   "cluster.walltime=00:30:00",
                   f"cluster.job_extra_directives=['--qos=short','--comment={tag}']",
                   cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    script = done.stdout
    for line in ("#SBATCH -p debug", "#SBATCH -A lab", "#SBATCH --cpus-per-task=2",
                 "#SBATCH -t 00:30:00", "#SBATCH --qos=short"):
        assert line in script, script
    assert f"{sys.executable} -m distributed.cli.dask_worker" in script
    time.sleep(1)
    assert _queue(tag) == []
    assert not list(tmp_path.rglob("*.zarr"))


@pytest.mark.slow
def test_a_multirun_as_batch_jobs_through_the_submitit_launcher(slurm, tmp_path):
    """Two jobs, each a Slurm job running an ordinary run; they share one cache."""
    cache = tmp_path / "cache"
    env_cache = {"VIABILITY_SWEEPS_CACHE": str(cache)}
    tag = tmp_path.name
    args = ["-m", "hydra/launcher=submitit_slurm", "model=slip", "grid=12,16",
            "hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1",
            "hydra.launcher.mem_gb=2", f"hydra.launcher.comment={tag}",
            f"hydra.sweep.dir={tmp_path / 'multirun'}"]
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
    _wait_queue_empty(tag)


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
    assert "with its unit" in refused(kind="slurm", memory="4", dry_run=True)  # not 4 bytes
    assert "at least 100MB" in refused(kind="slurm", memory="50MB", dry_run=True)
    assert "expected HH:MM:SS" in refused(kind="pbs", walltime="1-00:00:00", dry_run=True)
    assert "longer than 0" in refused(kind="slurm", walltime="00:00:00", dry_run=True)
    for key, value in (("start_timeout_s", 5.0), ("python", "/usr/bin/python3"),
                       ("log_directory", "/tmp"), ("interface", "ib0")):
        assert f"cluster.{key}: only for batch jobs" in refused(**{key: value})
    check_batch(ClusterConfig(kind="slurm", walltime="1-00:00:00", dry_run=True))
    check_batch(ClusterConfig(kind="pbs", queue="batch", account="a", dry_run=True))
    if shutil.which("qsub") is None:  # a submission needs the scheduler's submit command
        assert "'qsub' is not on this machine's PATH" in refused(kind="pbs")


@pytest.mark.parametrize(("kind", "lines"), [
    ("pbs", ("#PBS -q short", "#PBS -A lab", "ncpus=2", "#PBS -l walltime=00:30:00")),
    ("sge", ("#$ -q short", "#$ -P lab", "#$ -l h_rt=00:30:00"))])
def test_the_job_script_of_pbs_and_sge_says_the_keys_and_nothing_else(kind, lines, caplog):
    """The dry run's script on a machine without their schedulers (only Slurm runs here):
    the keys as directives, and no log line beside it (dask-jobqueue's PBS cluster says at
    INFO which resource specification it chose, once per cluster it builds)."""
    from pipeline.execution.batch import job_script

    caplog.set_level("INFO")
    script = job_script(ClusterConfig(kind=kind, queue="short", account="lab", cores=2,
                                      memory="3GB", walltime="00:30:00", dry_run=True))
    for line in lines:
        assert line in script, script
    assert f"{sys.executable} -m distributed.cli.dask_worker" in script
    assert [r.getMessage() for r in caplog.records if r.levelno >= 20] == []
