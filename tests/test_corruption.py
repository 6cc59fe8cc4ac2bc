"""A damaged store is detected (crc32c on every chunk) by ``python -m pipeline verify`` and by
the next run, which recomputes exactly what is damaged; it is never silently used."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import zarr

from pipeline.run import run
from pipeline.stores import cache, files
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


def test_every_chunk_of_every_store_is_written(computed):
    """Chunks holding only the fill value (all-NaN successors, all-False sets) are written
    too, so a chunk file that is missing is damage, never data."""
    _, stores, _ = computed
    for kind, store in stores.items():
        g = zarr.open_group(str(store), mode="r")
        arrays = cache.all_arrays(g)  # the transition store's flags in _progress/ too
        assert sorted(g.attrs["arrays"]) == [name for name, _ in arrays], kind
        for name, a in arrays:
            assert a.nchunks_initialized == a.nchunks, (kind, name)


def _all_nan_chunk(store):
    """A chunk file of next_state holding no successor at all (every pair failed)."""
    ns = zarr.open_group(str(store), mode="r")["next_state"]
    for index in np.ndindex(*ns.cdata_shape):
        if np.isnan(ns.blocks[index]).all():
            return store / "next_state" / ns.metadata.encode_chunk_key(index), index
    raise AssertionError("no all-NaN chunk on this grid")


def test_a_deleted_chunk_holding_only_the_fill_value_is_recomputed(make_cfg, tmp_path):
    """zarr skips writing such chunks by default, and a deleted one read back as NaN: as if
    every pair of the chunk failed (the reviewer's nslip case lost 77 fixed points)."""
    args = ("model=slip", "grid=40", "transition.chunk_points=16", "robust.eta_deg=[]")
    rep = run(make_cfg(*args), out_dir=tmp_path / "run0")
    store = tmp_path / "cache" / rep["stores"]["transition"].split("/cache/")[1]
    before = _arrays(store)
    victim, _ = _all_nan_chunk(store)
    victim.unlink()
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1 and "1 damaged" in check.stdout, check.stdout
    again = run(make_cfg(*args), out_dir=tmp_path / "run1")
    st = again["stages"]["transition"]
    assert st["chunks_computed"] == 1 and "1 corrupt" in st["why"]
    assert victim.exists()
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(store)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]


@pytest.mark.parametrize(("kind", "array"), [("viable", "S_V"), ("viable", "Q_V"),
                                             ("viable", "s"), ("transition", "alpha")])
def test_a_deleted_derived_or_coordinate_chunk_is_never_read_as_data(computed, make_cfg,
                                                                     tmp_path, kind, array):
    rep, stores, before = computed
    _chunk_files(stores[kind], array)[0].unlink()
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1 and kind in next(
        ln for ln in check.stdout.splitlines() if "CORRUPT" in ln), check.stdout
    again = _rerun(make_cfg, tmp_path, "run1")
    assert again["stages"][kind]["action"] == "computed"
    for name, values in before[kind].items():
        np.testing.assert_array_equal(_arrays(stores[kind])[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]


def test_a_store_marked_complete_without_an_array_is_not_reused(make_cfg, tmp_path):
    """A forged or stale ``complete: true`` over a store that lacks one of its arrays."""
    args = ("model=slip", "grid=30", "robust.eta_deg=[2.5]", "robust.modes=[one_step]")
    rep = run(make_cfg(*args), out_dir=tmp_path / "run0")
    (threshold,) = (tmp_path / "cache" / "threshold").glob("*.zarr")
    margin = zarr.open_group(str(threshold), mode="r")["margin"][...]
    shutil.rmtree(threshold / "margin")
    with pytest.warns(UserWarning, match="Consolidated metadata"):
        zarr.consolidate_metadata(str(threshold), zarr_format=3)  # the array leaves the index
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1 and "margin" in check.stdout, check.stdout
    again = run(make_cfg(*args), out_dir=tmp_path / "run1")
    assert again["thresholds"] == rep["thresholds"]
    np.testing.assert_array_equal(zarr.open_group(str(threshold), mode="r")["margin"][...],
                                  margin)


def test_a_truncated_root_metadata_is_named_and_the_store_replaced(computed, make_cfg,
                                                                   tmp_path):
    rep, stores, before = computed
    meta = stores["viable"] / "zarr.json"
    meta.write_bytes(meta.read_bytes()[:40])
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1, check.stdout + check.stderr
    line = next(ln for ln in check.stdout.splitlines() if "CORRUPT" in ln)
    assert str(stores["viable"]) in line and "unreadable metadata" in line
    again = _rerun(make_cfg, tmp_path, "run1")
    assert again["stages"]["viable"]["action"] == "computed"
    np.testing.assert_array_equal(_arrays(stores["viable"])["Q_V"], before["viable"]["Q_V"])
    assert again["counts"] == rep["counts"]


def test_a_truncated_cached_figure_is_redrawn_not_copied(computed, make_cfg, tmp_path):
    figs = sorted(p for p in (tmp_path / "cache" / "figures").glob("*.png"))
    first = (tmp_path / "run0" / figs[0].name.rsplit("-", 1)[0]).with_suffix(".png")
    good = figs[0].read_bytes()
    figs[0].write_bytes(good[:100])
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1 and figs[0].name in check.stdout, check.stdout
    again = _rerun(make_cfg, tmp_path, "run1")
    assert again["stages"]["figures"]["action"] == "computed"
    assert figs[0].read_bytes() == good == first.read_bytes()
    assert (tmp_path / "run1" / first.name).read_bytes() == good


def test_a_truncated_checkpoint_is_not_resumed_from(tmp_path):
    from pipeline.experiments.optimize import checkpoint_damage, load_checkpoint, save_checkpoint

    url = str(tmp_path / "pso" / "monoped-0123.json")
    save_checkpoint(url, {"swarm": {"iteration": 3}, "tally": {"wall_s": 1.5}})
    assert load_checkpoint(url) == {"swarm": {"iteration": 3}, "tally": {"wall_s": 1.5}}
    data = (tmp_path / "pso" / "monoped-0123.json").read_bytes()
    (tmp_path / "pso" / "monoped-0123.json").write_bytes(data[:-7])
    assert checkpoint_damage(url) is not None and load_checkpoint(url) is None
    check = run_cli("verify", f"store.root={tmp_path}", cwd=tmp_path)
    assert check.returncode == 1 and "monoped-0123.json" in check.stdout, check.stdout


def test_a_full_disk_leaves_no_partial_file(tmp_path, monkeypatch):
    """A cached figure or checkpoint written when the disk fills: the error propagates (the
    command line turns it into one line) and no ``*.partial`` debris stays behind."""
    import errno

    from fsspec.implementations.local import LocalFileSystem

    from pipeline.experiments.optimize import save_checkpoint

    real = LocalFileSystem.pipe_file

    def full(self, path, value, **kwargs):
        real(self, path, value[: len(value) // 2], **kwargs)  # half written, then no space
        raise OSError(errno.ENOSPC, "No space left on device", path)

    monkeypatch.setattr(LocalFileSystem, "pipe_file", full)
    with pytest.raises(OSError, match="No space"):
        files.write_checked(str(tmp_path / "figures" / "fig-0.png"), b"x" * 1000)
    with pytest.raises(OSError, match="No space"):
        save_checkpoint(str(tmp_path / "pso" / "m-0.json"), {"swarm": {}})
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == []


FULL_DISK = '''
import errno, os
if os.environ.get("FAKE_FULL_DISK"):  # every chunk write fails as on a full disk
    import zarr.storage._local as local
    real = local._put
    def _put(path, value, exclusive=False):
        if "/c/" in str(path):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, value, exclusive)
    local._put = _put
'''


def test_a_full_disk_is_one_line_naming_the_store_root_and_the_space_needed(tmp_path):
    """A chunk write that finds the disk full (in the driver or a worker) ends the run with
    one line: the file, ``store.root``, its free space, and what this run's stores take."""
    import shutil

    from tests.conftest import run_cli

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(FULL_DISK)
    root = tmp_path / "cache"
    env = {"FAKE_FULL_DISK": "1"}
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        done = run_cli("model=slip", "grid=10", f"store.root={root}", "cluster.n_workers=1",
                       cwd=tmp_path, extra_path=site)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1, done.stderr[-3000:]
    line = lines[0]
    free = shutil.disk_usage(tmp_path).free
    assert line.startswith("error: no space left on the device ("), line
    assert f"store.root={root} has " in line and " free, " in line, line
    # 100 points x (8 next state (s) + 1 outcome + 1 Q_V + 2 modes x (9 levels + 8)) bytes
    assert "this run's stores take up to 4.3 KiB uncompressed" in line, line
    assert "Traceback" not in done.stderr + done.stdout
    assert free > 0
