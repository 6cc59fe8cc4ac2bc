"""A damaged store is detected (crc32c on every chunk) by ``python -m pipeline verify`` and by
the next run, which recomputes exactly what is damaged; it is never silently used."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

from pipeline.run import run
from tests.conftest import run_cli

ARGS = ("model=slip", "grid=40", "transition.chunk_points=400", "robust.eta_deg=[2.5]",
        "robust.threshold=false")


def _chunk_files(store, array):
    return sorted(p for p in (store / array / "c").rglob("*") if p.is_file())


def _arrays(url):
    g = zarr.open_group(str(url), mode="r")
    return {name: a[...] for name, a in g.arrays()}


def _flip(path, offset=10):
    data = bytearray(path.read_bytes())
    data[min(offset, len(data) - 1)] ^= 0x40
    path.write_bytes(bytes(data))


@pytest.fixture
def computed(make_cfg, tmp_path):
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "run0")
    stores = {k: tmp_path / "cache" / v.split("/cache/")[1] for k, v in rep["stores"].items()}
    return rep, stores, {k: _arrays(v) for k, v in stores.items()}


def _rerun(make_cfg, tmp_path, name):
    return run(make_cfg(*ARGS), out_dir=tmp_path / name)


@pytest.mark.parametrize(("array", "damage"), [
    ("outcome", "flip"), ("next_state", "truncate"), ("outcome", "delete")])
def test_damaged_transition_chunk_is_detected_and_recomputed(computed, make_cfg, tmp_path,
                                                             array, damage):
    rep, stores, before = computed
    victim = _chunk_files(stores["transition"], array)[2]
    if damage == "flip":
        _flip(victim)
    elif damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:12])
    else:
        victim.unlink()
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1, check.stdout + check.stderr
    line = next(ln for ln in check.stdout.splitlines() if "CORRUPT" in ln)
    assert "transition" in line and "1 damaged" in line
    again = _rerun(make_cfg, tmp_path, "run1")
    st = again["stages"]["transition"]
    assert st["why"] == "recomputing 1 corrupt chunks (checksums)" and st["chunks_computed"] == 1
    after = _arrays(stores["transition"])
    for name, values in before["transition"].items():
        np.testing.assert_array_equal(after[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]
    ok = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert ok.returncode == 0 and "0 corrupt" in ok.stdout, ok.stdout


def test_damaged_derived_store_is_recomputed_not_reused(computed, make_cfg, tmp_path):
    rep, stores, before = computed
    (victim,) = _chunk_files(stores["viable"], "Q_V")
    _flip(victim, 5)
    again = _rerun(make_cfg, tmp_path, "run1")
    assert again["stages"]["transition"]["action"] == "reused"
    assert again["stages"]["viable"]["action"] == "computed"
    np.testing.assert_array_equal(_arrays(stores["viable"])["Q_V"], before["viable"]["Q_V"])
    assert again["counts"] == rep["counts"]


def test_damaged_template_starts_the_store_over(computed, make_cfg, tmp_path):
    rep, stores, before = computed
    (victim,) = _chunk_files(stores["transition"], "alpha")
    _flip(victim, 3)
    again = _rerun(make_cfg, tmp_path, "run1")
    assert "template is corrupt" in again["stages"]["transition"]["why"]
    after = _arrays(stores["transition"])
    np.testing.assert_array_equal(after["outcome"], before["transition"]["outcome"])


def test_verify_reports_incomplete_and_rejects_bad_arguments(tmp_path):
    assert run_cli("verify", "grid=3", cwd=tmp_path).returncode == 2
    missing = run_cli("verify", f"store.root={tmp_path / 'nothing'}", cwd=tmp_path)
    assert missing.returncode == 2 and "does not exist" in missing.stderr
