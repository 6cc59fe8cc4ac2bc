"""``store.root=s3://BUCKET/PREFIX``: the whole pipeline on an object store.

A local S3-compatible server (moto in server mode, on a free 127.0.0.1 port, in its own
session) stands in for S3. The pipeline reaches it exactly as it would reach AWS or any other
S3-compatible service: the credentials come from the standard AWS environment variables and
the endpoint from fsspec's environment config (``FSSPEC_S3_ENDPOINT_URL``); nothing about
either is in the command line, the stored config attributes or the report.

* a tiny SLIP run writes every store into the bucket, xarray opens them from there, a rerun
  reuses them, ``python -m pipeline verify`` checks them, and no stored JSON or run file
  contains the credentials or the endpoint;
* a run SIGKILLed mid-stage resumes on the object store with exactly the missing chunks and
  gives the arrays of an uninterrupted local-disk run bit for bit;
* an invalid bucket or an endpoint with no server fails before anything is computed: one line
  naming ``store.root``, exit status 2, within seconds.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("s3fs", reason="object-store tests need s3fs (pip install -e '.[test]')")
pytest.importorskip("moto.server", reason="object-store tests need moto[server]")

import s3fs  # noqa: E402
import xarray as xr  # noqa: E402
import zarr  # noqa: E402

from pipeline.stages.transition.store import PROGRESS  # noqa: E402
from pipeline.stores import cache, files  # noqa: E402
from tests.conftest import ROOT  # noqa: E402

BUCKET = "viability-test"
# dummy credentials, distinctive enough to grep for: they must never be stored anywhere
ACCESS_KEY = "VSTESTACCESSKEY0001"
SECRET_KEY = "vs-test-secret-key-never-stored"
REGION = "us-east-1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _s3_env(endpoint: str) -> dict[str, str]:
    """The environment of a pipeline subprocess: the machine's, with no AWS or fsspec settings
    of its own (no profile, no shared files), plus the dummy credentials and ``endpoint``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AWS_", "FSSPEC_"))}
    return {**env, "PYTHONPATH": str(ROOT), "CI": "true",
            "AWS_ACCESS_KEY_ID": ACCESS_KEY, "AWS_SECRET_ACCESS_KEY": SECRET_KEY,
            "AWS_DEFAULT_REGION": REGION, "AWS_EC2_METADATA_DISABLED": "true",
            "AWS_CONFIG_FILE": os.devnull, "AWS_SHARED_CREDENTIALS_FILE": os.devnull,
            "FSSPEC_S3_ENDPOINT_URL": endpoint}


class S3Server:
    """A running moto server and how to reach it (subprocesses: ``env``; this process:
    ``storage_options`` and ``fs``)."""

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self.env = _s3_env(endpoint)
        self.storage_options = {"endpoint_url": endpoint, "key": ACCESS_KEY,
                                "secret": SECRET_KEY}
        # no listings cache: the tests poll the bucket while another process writes to it
        self.fs = s3fs.S3FileSystem(**self.storage_options, use_listings_cache=False,
                                    skip_instance_cache=True)

    def url(self, prefix: str) -> str:
        return f"s3://{BUCKET}/{prefix}"

    def json(self, path: str) -> dict:
        return json.loads(self.fs.cat_file(path))


@pytest.fixture(scope="module")
def s3(tmp_path_factory) -> S3Server:
    """moto's S3 server on a free 127.0.0.1 port (own session; its process group is killed at
    the end) with an empty bucket."""
    port = _free_port()
    log = (tmp_path_factory.mktemp("moto") / "moto.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                             "-p", str(port)], stdout=log, stderr=subprocess.STDOUT,
                            env={k: v for k, v in os.environ.items()
                                 if not k.startswith(("AWS_", "FSSPEC_"))},
                            start_new_session=True)
    endpoint = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, "moto server exited at start (see moto.log)"
            try:
                urllib.request.urlopen(f"{endpoint}/", timeout=2).close()
                break
            except urllib.error.HTTPError:  # it answers
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                assert time.monotonic() < deadline, "moto server did not answer within 60 s"
                time.sleep(0.1)
        server = S3Server(endpoint)
        server.fs.mkdir(BUCKET)
        yield server
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log.close()


def _pipeline(s3: S3Server, *args: str, cwd: Path, timeout: float = 600,
              env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd,
                          env=env or s3.env, capture_output=True, text=True, timeout=timeout)


def _stage_line(stdout: str, stage: str) -> str:
    return next(ln for ln in stdout.splitlines() if f"stage {stage}" in ln)


def test_zarr_reaches_the_endpoint_through_fsspec_config(s3, monkeypatch):
    """The mechanism the pipeline relies on, in this process: ``fsspec.config.conf`` (what
    ``FSSPEC_S3_ENDPOINT_URL`` fills at import) and the AWS variables reach zarr's store,
    the store root probe and the cache helpers; the probe leaves nothing behind."""
    import fsspec

    from pipeline.stores import cache

    for name, value in _s3_env(s3.endpoint).items():
        if name.startswith("AWS_"):
            monkeypatch.setenv(name, value)
    monkeypatch.setitem(fsspec.config.conf, "s3", {"endpoint_url": s3.endpoint})
    root = s3.url("unit")
    assert files.probe_writable(root) is None  # writable: no reason against it
    ref = cache.store_ref(root, "viable", "slip", "0123456789abcdef0123")
    cache.write_arrays(ref, {"s": (["s"], np.linspace(0, 1, 5), {})},
                       {"Q_V": (["s"], np.array([0, 1, 1, 0, 1], bool), {})}, {"model": "slip"})
    assert cache.is_usable(ref.url)
    assert zarr.open_group(ref.url, mode="r")["Q_V"][...].tolist() == [0, 1, 1, 0, 1]
    names = [p.rsplit("/", 1)[1] for p in s3.fs.find(f"{BUCKET}/unit")]
    assert "zarr.json" in names and not [n for n in names if n.startswith(".write-probe")]
    assert SECRET_KEY not in s3.fs.cat_file(f"{BUCKET}/unit/viable/slip-{ref.key}.zarr/zarr.json"
                                            ).decode()


@pytest.mark.slow
def test_s3_run_reuse_verify_and_no_credentials_stored(s3, tmp_path):
    root = s3.url("e2e")
    args = ["model=slip", "grid=40", "robust.eta_deg=[2.5,5]", f"store.root={root}"]
    first = _pipeline(s3, *args, f"hydra.run.dir={tmp_path / 'run1'}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "computed" in _stage_line(first.stdout, "transition [slip]")

    stores = sorted(s3.fs.glob(f"{BUCKET}/e2e/*/*.zarr"))
    stages = {p.split("/")[-2] for p in stores}
    assert {"transition", "viable", "robust", "threshold"} <= stages, stores
    for store in stores:
        assert s3.json(f"{store}/zarr.json")["attributes"]["complete"] is True, store
    assert s3.fs.glob(f"{BUCKET}/e2e/figures/*.png")  # the figure cache is there too

    report = json.loads((tmp_path / "run1" / "report.json").read_text())
    url = report["stores"]["transition"]
    assert url.startswith(f"{root}/transition/") and url.endswith(".zarr")
    ds = xr.open_zarr(url, storage_options=s3.storage_options)
    assert ds.attrs["complete"] is True and ds.attrs["config"]["store"]["root"] == root
    assert ds["outcome"].shape == (40, 40) and ds["next_state"].shape == (40, 40, 1)
    assert set(np.unique(ds["outcome"].values)) <= {0, 1, 2, 3}

    second = _pipeline(s3, *args, f"hydra.run.dir={tmp_path / 'run2'}", cwd=tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "stage transition [slip]: reused" in second.stdout, second.stdout
    assert "stage viable [slip]: reused" in second.stdout
    assert sorted(s3.fs.glob(f"{BUCKET}/e2e/*/*.zarr")) == stores  # nothing new

    verify = _pipeline(s3, "verify", f"store.root={root}", cwd=tmp_path)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    lines = verify.stdout.splitlines()
    ok = {ln.split()[1] for ln in lines if ln.startswith("ok ")}
    assert ok == {f"s3://{p}" for p in stores}, verify.stdout
    assert f"{len(stores)} stores: {len(stores)} ok, 0 corrupt, 0 incomplete" in lines
    assert lines[-1].endswith(" ok, 0 corrupt") and lines[-1].split()[1] == "files"

    # neither the credentials nor the endpoint are in any stored metadata or run file
    secrets = [SECRET_KEY, ACCESS_KEY, s3.endpoint, s3.endpoint.split("//")[1]]
    metadata = [p for p in s3.fs.find(f"{BUCKET}/e2e") if p.endswith(".json")]
    assert len(metadata) > len(stores)  # groups and arrays
    for path in metadata:
        text = s3.fs.cat_file(path).decode()
        assert not [s for s in secrets if s in text], path
    run_files = [p for run in ("run1", "run2") for p in (tmp_path / run).rglob("*")
                 if p.is_file()]
    assert any(p.name == "report.json" for p in run_files)
    assert any(p.name == "config.yaml" for p in run_files)  # Hydra's record of the config
    for path in run_files:
        blob = path.read_bytes()
        assert not [s for s in secrets if s.encode() in blob], path


RESUME = ["model=nslip", "grid=200", "cluster.n_workers=1"]


@pytest.mark.slow
@pytest.mark.soak  # fault injection, minutes: pytest -m soak (not in CI)
def test_s3_sigkill_mid_stage_then_resume_is_bit_identical(s3, tmp_path):
    root = s3.url("resume")

    def flags() -> list[str]:
        return [p for p in s3.fs.glob(f"{BUCKET}/resume/transition/*.zarr/{PROGRESS}/c/*/*")
                if p.rsplit("/", 1)[1].isdigit()]

    cmd = [sys.executable, "-m", "pipeline", *RESUME, "transition.chunk_points=100",
           f"store.root={root}", f"hydra.run.dir={tmp_path / 'run1'}"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=s3.env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while len(flags()) < 20:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no 20 chunks completed within 180 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its Dask worker, at once
        proc.wait()
    time.sleep(1)  # let the server finish a request that had fully arrived
    (store,) = s3.fs.glob(f"{BUCKET}/resume/transition/*.zarr")
    assert s3.json(f"{store}/zarr.json")["attributes"]["complete"] is False
    total = int(np.prod(s3.json(f"{store}/{PROGRESS}/zarr.json")["shape"]))
    done_at_kill = len(flags())
    assert 20 <= done_at_kill < total

    resumed = _pipeline(s3, *RESUME, "transition.chunk_points=100", f"store.root={root}",
                        f"hydra.run.dir={tmp_path / 'run2'}", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    line = _stage_line(resumed.stdout, "transition")
    assert "resumed an incomplete store" in line, line
    missing = int(line.split("store: ")[1].split(" of ")[0])
    assert missing == total - done_at_kill
    computed = int(line.rsplit(", ", 1)[1].split("/")[0])
    assert computed == missing < total
    assert len(flags()) == total

    clean_root = tmp_path / "clean"  # uninterrupted, on local disk, default chunking
    clean = _pipeline(s3, *RESUME, f"store.root={clean_root}",
                      f"hydra.run.dir={tmp_path / 'run3'}", cwd=tmp_path)
    assert clean.returncode == 0, clean.stderr[-3000:]
    (clean_store,) = (clean_root / "transition").glob("*.zarr")
    assert clean_store.name == store.rsplit("/", 1)[1]  # same content key on either root
    a = zarr.open_group(f"s3://{store}", mode="r", storage_options=s3.storage_options)
    b = zarr.open_group(clean_store, mode="r")
    assert a.attrs["complete"] is True
    names = [name for name, _ in cache.all_arrays(b)]
    assert [name for name, _ in cache.all_arrays(a)] == names
    assert {"next_state", "outcome"} <= set(names)
    for name in names:
        if name == PROGRESS:  # one flag per chunk: its shape is the chunking's
            assert a[name][...].all() and b[name][...].all()
            continue
        x, y = a[name][...], b[name][...]
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs from the uninterrupted run"


@pytest.mark.slow
@pytest.mark.parametrize("case", ["invalid bucket", "no server"])
def test_unusable_s3_root_fails_fast_naming_store_root(s3, tmp_path, case):
    if case == "invalid bucket":  # too short for a bucket name: the server refuses it
        env, root = s3.env, "s3://ab/prefix"
    else:  # a port nobody listens on: botocore and s3fs would retry for half a minute
        env, root = _s3_env(f"http://127.0.0.1:{_free_port()}"), s3.url("unreachable")
    start = time.monotonic()
    result = _pipeline(s3, "model=slip", "grid=40", f"store.root={root}",
                       f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path, env=env, timeout=120)
    elapsed = time.monotonic() - start
    assert result.returncode == 2, result.stdout + result.stderr
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: store.root: "), result.stderr
    assert root in errors[0]
    assert SECRET_KEY not in result.stderr + result.stdout
    assert elapsed < 15, f"took {elapsed:.1f} s to fail"
    assert "stage " not in result.stdout  # nothing was computed
    assert not (tmp_path / "run" / "report.json").exists()
    if case == "no server":
        assert "no answer within" in errors[0]
    assert not s3.fs.glob(f"{BUCKET}/unreachable/**")


@pytest.mark.slow
@pytest.mark.soak  # a long fault scenario (about a minute): under -m soak
def test_s3_damage_is_named_by_verify_and_recomputed(s3, tmp_path):
    """On an object store too: a deleted chunk (all-fill-value or not), a store that lacks an
    array it lists, a truncated root zarr.json and a truncated cached figure are damage,
    never data: verify names each (exit 1), the next run recomputes what is damaged."""
    root = s3.url("damage")
    args = ["model=slip", "grid=30", "transition.chunk_points=100", "robust.eta_deg=[2.5]",
            "robust.modes=[one_step]", f"store.root={root}"]
    first = _pipeline(s3, *args, f"hydra.run.dir={tmp_path / 'run1'}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    report = json.loads((tmp_path / "run1" / "report.json").read_text())
    base = f"{BUCKET}/damage"
    transition = report["stores"]["transition"].split("://", 1)[1]
    viable = report["stores"]["viable"].split("://", 1)[1]
    before = {k: s3.fs.cat_file(f"{transition}/outcome/c/{k}") for k in ("0/0", "2/0")}
    s3.fs.rm(f"{transition}/next_state/c/0/0/0")  # a chunk file
    (threshold,) = s3.fs.glob(f"{base}/threshold/*.zarr")
    s3.fs.rm(f"{threshold}/margin", recursive=True)  # an array the store lists
    meta = s3.fs.cat_file(f"{viable}/zarr.json")
    s3.fs.pipe_file(f"{viable}/zarr.json", meta[:40])  # truncated root metadata
    (figure, *_) = [f for f in s3.fs.glob(f"{base}/figures/*.png")]
    s3.fs.pipe_file(figure, s3.fs.cat_file(figure)[:100])
    check = _pipeline(s3, "verify", f"store.root={root}", cwd=tmp_path)
    assert check.returncode == 1, check.stdout + check.stderr
    corrupt = [ln for ln in check.stdout.splitlines() if ln.startswith("CORRUPT")]
    assert len(corrupt) == 4, check.stdout
    for name in (transition, threshold, viable, figure):
        assert any(name in ln for ln in corrupt), (name, check.stdout)
    again = _pipeline(s3, *args, f"hydra.run.dir={tmp_path / 'run2'}", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    rerun = json.loads((tmp_path / "run2" / "report.json").read_text())
    assert rerun["stages"]["transition"]["chunks_computed"] == 1
    assert rerun["counts"] == report["counts"]
    assert rerun["thresholds"] == report["thresholds"]
    assert {k: s3.fs.cat_file(f"{transition}/outcome/c/{k}") for k in before} == before
    ok = _pipeline(s3, "verify", f"store.root={root}", cwd=tmp_path)
    assert ok.returncode == 0 and "0 corrupt" in ok.stdout, ok.stdout
