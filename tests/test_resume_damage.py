"""Damage inside an incomplete (killed) transition store never wedges it: the resume checks
the store first — a damaged flag or template starts it over, a flagged chunk whose data are
damaged is computed again — and the run ends bit-identical to an uninterrupted one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.run import run
from pipeline.stores import cache
from pipeline.stores.chunked import PROGRESS

ARGS = ("model=slip", "grid=24", "transition.chunk_points=100", "robust.eta_deg=[2.5]",
        "robust.threshold=false", "bifurcation.enabled=false")


def _arrays(url: str) -> dict[str, np.ndarray]:
    return {n: a[...] for n, a in cache.all_arrays(zarr.open_group(url, mode="r"))}


def _killed(url: str, unset: int) -> list[tuple[int, ...]]:
    """The complete store as a killed run leaves it: not complete, the last ``unset`` chunks'
    flags and data files gone; returns the chunks still flagged."""
    group = zarr.open_group(url, mode="r+")
    group.attrs["complete"] = False
    flags = group[PROGRESS]
    chunks = list(np.ndindex(flags.shape))
    for index in chunks[-unset:]:
        for name in ("next_state", "outcome"):
            key = "/".join(map(str, index + ((0,) if name == "next_state" else ())))
            (Path(url) / name / "c" / key).unlink()
        (Path(url) / PROGRESS / "c" / "/".join(map(str, index))).unlink()
    return chunks[:-unset]


@pytest.mark.parametrize("damage", ["flag", "data"])
def test_damage_in_a_killed_store_is_repaired_by_the_resume(make_cfg, tmp_path, damage):
    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    before = {k: _arrays(v) for k, v in rep["stores"].items()}
    flagged = _killed(url, unset=2)
    victim = flagged[1]
    if damage == "flag":  # a truncated flag chunk: it failed its checksum on every rerun
        path = Path(url) / PROGRESS / "c" / "/".join(map(str, victim))
    else:  # a truncated data chunk under a set flag: it was marked complete unread
        path = Path(url) / "outcome" / "c" / "/".join(map(str, victim))
    path.write_bytes(path.read_bytes()[:5])
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    st = again["stages"]["transition"]
    assert st["action"] == "computed", st
    if damage == "flag":
        assert "starting over" in st["why"], st
    else:
        assert st["chunks_computed"] == 3, st  # the 2 missing and the damaged one
    for name, values in before["transition"].items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]
    assert cache.verify_group(url) == [] and cache.is_complete(url)


@pytest.mark.parametrize("damage", [None, "flag", "data"])
def test_verify_names_the_damage_inside_a_killed_store(make_cfg, tmp_path, damage):
    """A killed store is "incomplete" (exit 0); damage in what it has written is CORRUPT."""
    from tests.conftest import run_cli

    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    victim = _killed(url, unset=2)[1]
    where = {"flag": PROGRESS, "data": "outcome"}.get(damage)
    if where is not None:
        path = Path(url) / where / "c" / "/".join(map(str, victim))
        path.write_bytes(path.read_bytes()[:5])
    proc = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    line = next(ln for ln in proc.stdout.splitlines() if "/transition/" in ln)
    if damage is None:
        assert proc.returncode == 0 and line.startswith("incomplete"), proc.stdout
    elif damage == "flag":
        assert proc.returncode == 1 and "incomplete, and the incomplete store is damaged" \
            in line and "starting over" in line, line
    else:
        assert proc.returncode == 1 and f"1 written chunks damaged ({list(victim)})" in line, \
            line


@pytest.mark.parametrize("manifest_kept", [True, False])
def test_chunks_moved_inside_a_killed_store_are_not_resumed_as_data(make_cfg, tmp_path,
                                                                    manifest_kept):
    """Two written chunks of a killed store swapped (outcome and next_state alike: every
    checksum and the map's invariant hold): each task sealed its chunk's files to its place,
    so the resume finds both, recomputes them, and verify names them first."""
    import shutil

    from tests.conftest import run_cli

    rep = run(make_cfg(*ARGS), out_dir=tmp_path / "a")
    url = rep["stores"]["transition"]
    before = {k: _arrays(v) for k, v in rep["stores"].items()}
    flagged = _killed(url, unset=2)
    if not manifest_kept:
        (Path(url) / "manifest.json").unlink()
    outcome = zarr.open_group(url, mode="r")["outcome"]
    a, b = next((a, b) for a in flagged for b in flagged if a < b
                and outcome.blocks[a].shape == outcome.blocks[b].shape
                and not np.array_equal(outcome.blocks[a], outcome.blocks[b]))
    for name, tail in (("outcome", ()), ("next_state", (0,))):
        pa = Path(url, name, "c", *map(str, (*a, *tail)))
        pb = Path(url, name, "c", *map(str, (*b, *tail)))
        tmp = tmp_path / "swap"
        shutil.copyfile(pa, tmp)
        shutil.copyfile(pb, pa)
        shutil.copyfile(tmp, pb)
    proc = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert proc.returncode == 1 and "2 written chunks damaged" in proc.stdout, proc.stdout
    for name in ("viable",):
        shutil.rmtree(rep["stores"][name])
    again = run(make_cfg(*ARGS), out_dir=tmp_path / "b")
    assert again["stages"]["transition"]["chunks_computed"] == 4  # 2 missing, 2 moved
    for name, values in before["transition"].items():
        np.testing.assert_array_equal(_arrays(url)[name], values, err_msg=name)
    assert again["counts"] == rep["counts"]
