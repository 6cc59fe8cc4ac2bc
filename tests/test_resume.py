"""A run killed (SIGKILL) mid-stage resumes, computes only the missing chunks, and gives the
same store bit for bit as an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from pipeline.stages.transition.store import PROGRESS
from tests.conftest import ROOT, run_cli

ARGS = ["model=nslip", "grid=120", "cluster.n_workers=1"]


def _flags(store_root):
    """Completion flags written so far (not zarr's temporary files of writes in flight)."""
    return [p for p in (store_root / "transition").glob(f"*.zarr/{PROGRESS}/c/*/*")
            if p.name.isdigit()]


@pytest.mark.slow
def test_sigkill_mid_stage_then_resume_is_bit_identical(tmp_path):
    killed_root = tmp_path / "killed"
    cmd = [sys.executable, "-m", "pipeline", *ARGS, "transition.chunk_points=100",
           f"store.root={killed_root}", f"hydra.run.dir={tmp_path / 'run1'}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(_flags(killed_root)) < 20:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline, "no chunk completed within 120 s"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its Dask workers, at once
    proc.wait()
    (store,) = (killed_root / "transition").glob("*.zarr")
    attrs = json.loads((store / "zarr.json").read_text())["attributes"]
    assert attrs["complete"] is False
    flags_meta = json.loads((store / PROGRESS / "zarr.json").read_text())
    total = int(np.prod(flags_meta["shape"]))
    done_at_kill = len(_flags(killed_root))
    assert 20 <= done_at_kill < total

    resumed = run_cli(*ARGS, "transition.chunk_points=100", f"store.root={killed_root}",
                      f"hydra.run.dir={tmp_path / 'run2'}", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    line = next(ln for ln in resumed.stdout.splitlines() if "stage transition" in ln)
    assert "resumed an incomplete store" in line, line
    missing = int(line.split("store: ")[1].split(" of ")[0])
    assert missing == total - done_at_kill
    computed = int(line.rsplit(", ", 1)[1].split("/")[0])
    assert computed == missing < total

    clean_root = tmp_path / "clean"  # uninterrupted, and with the default chunking
    clean = run_cli(*ARGS, f"store.root={clean_root}", f"hydra.run.dir={tmp_path / 'run3'}",
                    cwd=tmp_path)
    assert clean.returncode == 0, clean.stderr
    (clean_store,) = (clean_root / "transition").glob("*.zarr")
    assert clean_store.name == store.name  # same content key
    a, b = xr.open_zarr(store), xr.open_zarr(clean_store)
    assert a.attrs["complete"] is True
    np.testing.assert_array_equal(a["outcome"].values, b["outcome"].values)
    assert a["next_state"].values.tobytes() == b["next_state"].values.tobytes()
