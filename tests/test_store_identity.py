"""A store is what its path says it is: a store copied under another key, or one whose own
metadata (an array's or a subgroup's ``zarr.json``) is damaged behind the root's consolidated
metadata, is found by ``verify`` and replaced by the next run, never read as data."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.run import run
from pipeline.stores import cache
from tests.conftest import run_cli

ARGS = ("model=slip", "grid=24", "transition.chunk_points=200", "robust.eta_deg=[2.5]",
        "robust.threshold=false", "bifurcation.enabled=false")


def _arrays(url: str) -> dict[str, np.ndarray]:
    g = zarr.open_group(url, mode="r")
    return {name: a[...] for name, a in cache.all_arrays(g)}


def _local(url: str) -> Path:
    return Path(url)


def _verify(tmp_path: Path) -> tuple[int, str]:
    proc = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    return proc.returncode, proc.stdout + proc.stderr


def test_a_store_copied_under_another_key_is_not_reused(make_cfg, tmp_path):
    """The 1860 J map copied to where the 1900 J map belongs: verify says so, and the 1900 J
    run computes its own map (its counts are a clean 1900 J run's), never 1860 J's."""
    base = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    clean = run(make_cfg(*ARGS, "model.energy=1900", store=tmp_path / "clean"),
                out_dir=tmp_path / "clean_run")
    assert clean["counts"] != base["counts"]  # the two energies differ on this grid
    wanted = tmp_path / "cache" / Path(clean["stores"]["transition"]).relative_to(
        tmp_path / "clean")
    shutil.copytree(_local(base["stores"]["transition"]), wanted)
    code, text = _verify(tmp_path)
    assert code == 1 and "CORRUPT" in text and "key" in text, text
    again = run(make_cfg(*ARGS, "model.energy=1900"), out_dir=tmp_path / "b")
    assert again["stages"]["transition"]["action"] == "computed"
    assert again["counts"] == clean["counts"]
    for name, values in _arrays(clean["stores"]["transition"]).items():
        np.testing.assert_array_equal(_arrays(again["stores"]["transition"])[name], values,
                                      err_msg=name)


@pytest.mark.parametrize("member", ["next_state", "_progress", "_progress/chunk_complete"])
def test_a_damaged_member_metadata_in_a_transition_store_starts_it_over(make_cfg, tmp_path,
                                                                         member):
    """A truncated ``zarr.json`` of an array or subgroup (the root's consolidated copy still
    reads): verify reports it, the next run starts the store over, bit-identical after."""
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    before = _arrays(url)
    meta = _local(url) / member / "zarr.json"
    meta.write_text(meta.read_text()[:40])
    code, text = _verify(tmp_path)
    assert code == 1 and "CORRUPT" in text and "transition" in text, text
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    assert again["stages"]["transition"]["action"] == "computed"
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]
    code, text = _verify(tmp_path)
    assert code == 0, text


def test_a_damaged_member_metadata_in_a_derived_store_is_recomputed(make_cfg, tmp_path):
    """An emptied array ``zarr.json`` in the viable store: verify reports it, the next run
    recomputes the store (not reused), with the same sets."""
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["viable"]
    before = _arrays(url)
    (_local(url) / "Q_V" / "zarr.json").write_text("")
    code, text = _verify(tmp_path)
    assert code == 1 and "CORRUPT" in text and "viable" in text, text
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    assert again["stages"]["viable"]["action"] == "computed"
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)


def test_a_chunk_copied_to_another_place_in_the_map_is_found(make_cfg, tmp_path):
    """A valid next_state chunk copied over another (its checksum holds: it is another
    place's data): verify reports the chunk, and the next run recomputes exactly it."""
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    before = _arrays(url)
    next_state = zarr.open_group(url, mode="r")["next_state"]
    files = {i: _local(url) / "next_state" / "c" / "/".join(map(str, (*i, 0)))
             for i in np.ndindex(next_state.cdata_shape[:-1])}
    ok = {i: np.isfinite(next_state.blocks[(*i, 0)]).all(-1) for i in files}
    src, dst = next((a, b) for a in files for b in files
                    if a != b and ok[a].shape == ok[b].shape
                    and not np.array_equal(ok[a], ok[b]))
    shutil.copyfile(files[src], files[dst])
    code, text = _verify(tmp_path)
    assert code == 1 and f"chunk {list(dst)}" in text, text
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    st = again["stages"]["transition"]
    assert st["action"] == "computed" and st["chunks_computed"] == 1, st
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]


def _copied_over_and_rerun(make_cfg, tmp_path, own: dict, foreign: dict):
    """Copy ``foreign``'s transition store over ``own``'s and rerun ``own``'s config: (the
    rerun's report, ``own``'s arrays before, after)."""
    url = own["stores"]["transition"]
    before = _arrays(url)
    shutil.rmtree(url)
    shutil.copytree(foreign["stores"]["transition"], url)
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    return again, before, _arrays(url)


def test_a_refined_map_copied_over_the_dense_one_is_redone_in_the_dense_chunks(make_cfg,
                                                                                tmp_path):
    """The damaged store's own attributes (its chunking among them) are not trusted: the
    replacement has the dense map's chunks and flags, as a clean run writes them."""
    dense = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    refined = run(make_cfg(*ARGS, "transition.refine=4"), out_dir=tmp_path / "r")
    again, before, after = _copied_over_and_rerun(make_cfg, tmp_path, dense, refined)
    assert again["stages"]["transition"]["action"] == "computed"
    assert sorted(after) == sorted(before)
    for name, values in before.items():
        np.testing.assert_array_equal(after[name], values, err_msg=name)


def test_a_store_without_its_root_metadata_is_reported(make_cfg, tmp_path):
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    (_local(rep["stores"]["viable"]) / "zarr.json").unlink()
    code, text = _verify(tmp_path)
    assert code == 1 and "CORRUPT" in text and "no root zarr.json" in text, text


def test_a_map_of_another_shape_copied_over_this_one_is_redone(make_cfg, tmp_path):
    """A 4-D monoped map copied where the 2-D SLIP map belongs (its chunking has four axes):
    the run starts the store over (found by the fuzzer: it crashed on the foreign chunking)."""
    slip = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    mono = run(make_cfg("model=monoped", "grid=4", "robust.threshold=false",
                        "robust.boxes=[[2.5,0.05]]", "robust.eta=[]"), out_dir=tmp_path / "m")
    again, before, after = _copied_over_and_rerun(make_cfg, tmp_path, slip, mono)
    assert again["stages"]["transition"]["action"] == "computed"
    for name, values in before.items():
        np.testing.assert_array_equal(after[name], values, err_msg=name)
    assert again["counts"] == slip["counts"]
