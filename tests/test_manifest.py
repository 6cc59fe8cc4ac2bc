"""Every chunk of a complete store is bound to its place (store key, array, chunk index): a
valid chunk moved, swapped, or copied from another array or store, an edited attribute, a
deleted manifest: each is damage that ``verify`` names, never data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.run import run
from pipeline.stores import cache, manifest
from pipeline.stores.cache import ArraySpec, StoreRef
from tests.conftest import run_cli

ARGS = ("model=slip", "grid=24", "transition.chunk_points=200", "robust.eta_deg=[2.5]",
        "bifurcation.enabled=false")


def _store(root: Path, key: str, values: dict[str, np.ndarray]) -> str:
    """A complete derived store of 1-D arrays in chunks of 4, under ``key``."""
    ref = StoreRef("toy", key, str(root / "toy" / f"m-{key}.zarr"))
    specs = {n: ArraySpec(["x"], v.shape, v.dtype, chunks=(4,)) for n, v in values.items()}
    with cache.derived_store(ref, specs, {}) as created:
        group, _ = created
        for name, v in values.items():
            group[name][...] = v
    return ref.url


def _chunk(url: str, name: str, i: int) -> Path:
    return Path(url) / name / "c" / str(i)


@pytest.fixture
def toy(tmp_path):
    values = {"a": np.arange(12.0), "b": np.arange(12.0) ** 2}
    return _store(tmp_path, "0" * 20, values), values


def test_a_clean_store_verifies_and_its_manifest_binds_every_chunk(toy):
    url, _ = toy
    assert cache.verify_group(url) == []
    doc = json.loads((Path(url) / manifest.MANIFEST).read_text())
    assert {n: sorted(c) for n, c in doc["chunks"].items()} == {
        "a": ["c/0", "c/1", "c/2"], "b": ["c/0", "c/1", "c/2"]}


def test_two_swapped_chunks_of_one_array_are_both_found(toy):
    url, _ = toy
    one, two = _chunk(url, "a", 0), _chunk(url, "a", 2)
    b1, b2 = one.read_bytes(), two.read_bytes()
    one.write_bytes(b2)
    two.write_bytes(b1)
    assert {(n, i) for n, i, _ in cache.verify_group(url)} == {("a", (0,)), ("a", (2,))}
    assert not cache.is_usable(url)


def test_a_chunk_copied_from_another_array_is_found(toy):
    url, _ = toy
    shutil.copyfile(_chunk(url, "b", 1), _chunk(url, "a", 1))
    assert [(n, i) for n, i, _ in cache.verify_group(url)] == [("a", (1,))]


def test_a_chunk_copied_from_another_store_is_found_even_with_the_same_bytes(tmp_path, toy):
    """Same array, same place, same values, other key: the key is in every digest."""
    url, values = toy
    other = _store(tmp_path, "1" * 20, values)
    assert _chunk(other, "a", 1).read_bytes() == _chunk(url, "a", 1).read_bytes()
    doc = json.loads((Path(other) / manifest.MANIFEST).read_text())
    doc["chunks"]["a"]["c/1"] = json.loads(
        (Path(url) / manifest.MANIFEST).read_text())["chunks"]["a"]["c/1"]
    (Path(other) / manifest.MANIFEST).write_text(json.dumps(doc))  # its digest copied too
    assert [(n, i) for n, i, _ in cache.verify_group(other)] == [("a", (1,))]


@pytest.mark.parametrize("where", ["array", "root"])
def test_an_edited_attribute_is_found(toy, where):
    """Edited both in the node's own ``zarr.json`` and in the root's consolidated copy (so no
    disagreement between them gives it away): the manifest's metadata digest does."""
    url, _ = toy
    root = Path(url) / "zarr.json"
    doc = json.loads(root.read_text())
    if where == "array":
        own = Path(url) / "a" / "zarr.json"
        meta = json.loads(own.read_text())
        meta["attributes"]["units"] = "deg"
        own.write_text(json.dumps(meta))
        doc["consolidated_metadata"]["metadata"]["a"]["attributes"]["units"] = "deg"
    else:
        doc["attributes"]["model"] = "another"
    root.write_text(json.dumps(doc))
    assert [n for n, _, _ in cache.verify_group(url)] == ["<metadata>"]


def test_the_completion_flag_is_outside_the_metadata_digest(toy):
    """The flag is written after the manifest (and cleared by a repair): flipping it, with no
    new binding, leaves the store bound; any other attribute does not."""
    url, _ = toy
    group = zarr.open_group(url, mode="r+")
    group.attrs["complete"] = False
    group.attrs["complete"] = True  # (zarr rewrites the root zarr.json each time)
    assert cache.verify_group(url) == []
    group.attrs["model"] = "other"
    assert [n for n, _, _ in cache.verify_group(url)] == ["<metadata>"]


@pytest.mark.parametrize("damage", ["delete", "truncate", "key"])
def test_a_damaged_manifest_makes_the_store_unusable(toy, damage):
    url, _ = toy
    path = Path(url) / manifest.MANIFEST
    if damage == "delete":
        path.unlink()
    elif damage == "truncate":
        path.write_text(path.read_text()[:30])
    else:
        path.write_text(path.read_text().replace("0" * 20, "2" * 20))
    assert [n for n, _, _ in cache.verify_group(url)][:1] == ["<manifest>"]
    assert not cache.is_usable(url)


def test_a_chunk_that_fails_its_checksum_is_never_bound(tmp_path):
    """Damage before completion: binding refuses (the store stays incomplete)."""
    url = _store(tmp_path, "3" * 20, {"a": np.arange(8.0)})
    cache.open_group(url, mode="r+").attrs["complete"] = False
    chunk = _chunk(url, "a", 1)
    data = bytearray(chunk.read_bytes())
    data[0] ^= 0xFF
    chunk.write_bytes(bytes(data))
    with pytest.raises(manifest.BindError, match=r"chunk \[1\] of a"):
        cache.mark_complete(url)
    assert not cache.is_complete(url)


# the findings, end to end


def _arrays(url: str) -> dict[str, np.ndarray]:
    return {name: a[...] for name, a in cache.all_arrays(zarr.open_group(url, mode="r"))}


def _verify(tmp_path: Path) -> tuple[int, str]:
    proc = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    return proc.returncode, proc.stdout + proc.stderr


def test_a_whole_map_chunk_moved_to_another_place_is_found(make_cfg, tmp_path):
    """Outcome and next state of one chunk copied over another's (the map's own invariant,
    next_state finite exactly where ok, still holds): verify names the chunk, the next run
    computes exactly it, the sets as before."""
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    before = _arrays(url)
    outcome = zarr.open_group(url, mode="r")["outcome"]
    chunks = list(np.ndindex(outcome.cdata_shape))
    src, dst = next((a, b) for a in chunks for b in chunks if a != b
                    and outcome.blocks[a].shape == outcome.blocks[b].shape
                    and not np.array_equal(outcome.blocks[a], outcome.blocks[b]))
    for name, index in (("outcome", ()), ("next_state", (0,))):
        path = Path(url) / name / "c"
        shutil.copyfile(path.joinpath(*map(str, (*src, *index))),
                        path.joinpath(*map(str, (*dst, *index))))
    code, text = _verify(tmp_path)
    assert code == 1 and f"chunk {list(dst)}" in text, text
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    st = again["stages"]["transition"]
    assert st["action"] == "computed" and st["chunks_computed"] == 1, st
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]


def test_the_one_step_margin_copied_over_the_invariant_one_is_found(make_cfg, tmp_path):
    """Two stores of one layout: the one-step threshold's margin chunk copied into the
    invariant one's. verify says so; the next run recomputes it, the margins as before."""
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    inv, one = rep["stores"]["threshold_invariant"], rep["stores"]["threshold_one_step"]
    before = _arrays(inv)
    chunk = next(p.relative_to(one) for p in (Path(one) / "margin").rglob("c/*")
                 if p.is_file())
    assert (Path(one) / chunk).read_bytes() != (Path(inv) / chunk).read_bytes()
    shutil.copyfile(Path(one) / chunk, Path(inv) / chunk)
    code, text = _verify(tmp_path)
    assert code == 1 and "threshold" in text and "margin" in text, text
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    for name, values in before.items():
        np.testing.assert_array_equal(_arrays(inv)[name], values, err_msg=name)
    assert again["robust"] == rep["robust"]
    assert _verify(tmp_path)[0] == 0


def test_a_cached_file_copied_under_another_key_with_its_digest_is_not_reused(tmp_path):
    """Figures: the digest beside a file covers its name (its key) too."""
    from pipeline.stores import files

    a, b = tmp_path / "fig-aaaa.png", tmp_path / "fig-bbbb.png"
    files.write_checked(str(a), b"figure A")
    assert files.read_checked(str(a)) == b"figure A"
    shutil.copyfile(a, b)
    shutil.copyfile(f"{a}.sha256", f"{b}.sha256")
    assert files.read_checked(str(b)) is None
    assert "another key" in files.file_damage(str(b))


def test_a_swarm_checkpoint_copied_under_another_key_is_not_resumed(tmp_path):
    from pipeline.experiments import optimize

    a, b = tmp_path / "pso" / "m-aaaa.json", tmp_path / "pso" / "m-bbbb.json"
    optimize.save_checkpoint(str(a), {"swarm": [1, 2], "tally": {}})
    assert optimize.load_checkpoint(str(a)) == {"swarm": [1, 2], "tally": {}}
    shutil.copyfile(a, b)
    assert optimize.checkpoint_damage(str(b)) is not None
    assert optimize.load_checkpoint(str(b)) is None


def test_a_damaged_derived_store_is_logged_as_damaged_and_what(make_cfg, tmp_path):
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    chunk = next(p for p in (Path(rep["stores"]["viable"]) / "Q_V" / "c").rglob("*")
                 if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[:5])
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    why = again["stages"]["viable"]["why"]
    assert why.startswith("a damaged store with this key") and "Q_V[" in why, why
