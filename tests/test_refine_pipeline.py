"""Edge refinement through the pipeline: a refined run's sets, margins, thresholds and robust
sets equal the dense run's bit for bit (SLIP, NSLIP, the energy sweep, the 4-D monoped); the
refined store is an ordinary transition store (flags per point, verify, resume)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipeline.engine.checks import ConfigError
from pipeline.execution.map_blocks import read_corners
from pipeline.run import run
from pipeline.stages.transition.store import PROGRESS
from pipeline.stores import cache


def same_results(refined: dict, dense: dict) -> None:
    """Everything the sets decide is identical; the stores of the sets too."""
    assert refined["counts"] == dense["counts"]
    assert refined["thresholds"] == dense["thresholds"]
    assert refined["outcomes"] == dense["outcomes"]

    def rows(rep: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "store"} for r in rep["robust"]]

    assert rows(refined) == rows(dense)
    for name, url in dense["stores"].items():
        if name in ("transition", "bifurcation"):  # the basins read the map's values
            continue
        a, b = cache.open_group(refined["stores"][name]), cache.open_group(url)
        assert sorted(a.array_keys()) == sorted(b.array_keys())
        for key in b.array_keys():  # NaN where the model gives no next apex: equal too
            np.testing.assert_array_equal(a[key][...], b[key][...], err_msg=f"{name} {key}")
    for r_row, d_row in zip(refined["robust"], dense["robust"], strict=True):
        a, b = cache.open_group(r_row["store"]), cache.open_group(d_row["store"])
        for key in b.array_keys():
            assert np.array_equal(a[key][...], b[key][...]), (d_row["mode"], key)


@pytest.mark.parametrize("model", ["slip", "nslip"])
def test_refined_run_equals_the_dense_run(make_cfg, tmp_path, model):
    common = (f"model={model}", "grid=161", "transition.chunk_points=1024",
              "robust.eta_deg=[0,2.5,5,7.5,10]")
    dense = run(make_cfg(*common), out_dir=tmp_path / "dense")
    refined = run(make_cfg(*common, "transition.refine=16"), out_dir=tmp_path / "refined")
    assert refined["stores"]["transition"] != dense["stores"]["transition"]
    # blocks next to chunk boundaries too: chunks of ~16 x 1024 points, whole coarse blocks
    chunks = cache.open_group(refined["stores"]["transition"])["outcome"].chunks
    assert chunks[0] < 161 and chunks[0] % 16 == 0, chunks
    same_results(refined, dense)
    # the store: every point flagged; the simulated ones are the model's own values
    t = xr.open_zarr(refined["stores"]["transition"])
    d = xr.open_zarr(dense["stores"]["transition"])
    simulated = t.simulated.values.astype(bool)
    assert 0.1 < simulated.mean() < 0.6  # a 161^2 grid saves little; 4000^2: BENCHMARKS.md
    assert np.array_equal(t.outcome.values, d.outcome.values)
    assert np.array_equal(t.next_state.values[simulated], d.next_state.values[simulated],
                          equal_nan=True)
    assert float(t.fill_error.values[simulated].max()) == 0.0
    filled_ok = ~simulated & (d.outcome.values == 0)
    dev = np.abs(t.next_state.values - d.next_state.values)[filled_ok]
    assert np.all(dev <= t.fill_error.values[filled_ok])
    # every lookup is the dense map's: the same successor corners at every point
    values = [t.s.values]
    rows = slice(0, t.sizes["s"])
    assert np.array_equal(read_corners(rows, refined["stores"]["transition"], values),
                          read_corners(rows, dense["stores"]["transition"], values))
    stats = cache.open_group(refined["stores"]["transition"]).attrs["refinement"]
    assert stats["simulated"] == simulated.sum()
    assert not cache.verify_group(refined["stores"]["transition"])
    # reused like any store
    again = run(make_cfg(*common, "transition.refine=16"), out_dir=tmp_path / "again")
    assert again["stages"]["transition"]["action"] == "reused"


@pytest.mark.parametrize("model", ["slip", "nslip"])
def test_the_default_k_equals_the_dense_run(make_cfg, tmp_path, model):
    """k = 64 (the default's k from 1600 nodes) on a grid of 4 x 4 of its blocks, across
    chunk boundaries: every set store, the thresholds and the lookups are the dense run's."""
    common = (f"model={model}", "grid=257", "transition.chunk_points=1024",
              "robust.eta_deg=[0,5,10]")
    dense = run(make_cfg(*common, "transition.refine=0"), out_dir=tmp_path / "dense")
    refined = run(make_cfg(*common, "transition.refine=64"), out_dir=tmp_path / "refined")
    group = cache.open_group(refined["stores"]["transition"])
    assert group["outcome"].chunks[0] < 257 and group.attrs["refinement"]["simulated"] < 257**2
    same_results(refined, dense)
    values = [cache.open_group(dense["stores"]["transition"])["s"][...]]
    rows = slice(0, 257)
    assert np.array_equal(read_corners(rows, refined["stores"]["transition"], values),
                          read_corners(rows, dense["stores"]["transition"], values))


def test_a_killed_refinement_redoes_only_its_unflagged_chunks(make_cfg, tmp_path):
    cfg = ("model=slip", "grid=129", "transition.chunk_points=1024", "robust.eta_deg=[5]",
           "transition.refine=8")
    first = run(make_cfg(*cfg), out_dir=tmp_path / "first")
    url = first["stores"]["transition"]
    clean = cache.open_group(url).attrs["refinement"]
    names = ("next_state", "outcome", "simulated", "fill_error")
    saved = {k: cache.open_group(url)[k][...] for k in names}
    # a run killed midway: not complete, half of the chunks never written
    group = cache.open_group(url, mode="r+")
    group.attrs["complete"] = False
    flags = group[PROGRESS]
    lost = [i for n, i in enumerate(np.ndindex(flags.shape)) if n % 2]
    chunk = tuple(group.attrs["chunk"])
    for index in lost:
        flags[index] = 0
        region = tuple(slice(i * c, (i + 1) * c) for i, c in zip(index, chunk, strict=True))
        group["simulated"][region] = 0
        group["next_state"][region] = np.nan
    resumed = run(make_cfg(*cfg), out_dir=tmp_path / "resumed")
    assert resumed["stages"]["transition"]["action"] == "computed"
    stats = cache.open_group(url).attrs["refinement"]
    # the attribute describes the whole store, not only the chunks this run redid
    assert stats["chunks_refined_by_this_run"] == len(lost) < stats["chunks"]
    for key in ("simulated", "simulated_by_phase", "chunks_refined", "levels", "final_blocks"):
        assert stats[key] == clean[key], key
    for k, v in saved.items():
        assert np.array_equal(cache.open_group(url)[k][...], v, equal_nan=True), k
    same_results(resumed, first)


def test_refined_energy_sweep_equals_the_dense_sweep(make_cfg, tmp_path):
    """At each energy of the sweep (3000 J: NSLIP's Q_N is a sliver about a column wide)."""
    common = ("model=nslip", "grid=121", "sweep.enabled=true", "robust.eta_deg=[7.5]",
              "sweep.energies_J=[1860,2400,3000]", "robust.modes=[one_step]")
    dense = run(make_cfg(*common), out_dir=tmp_path / "dense")
    refined = run(make_cfg(*common, "transition.refine=8"), out_dir=tmp_path / "refined")

    def levels(rep: dict) -> list[dict]:
        return [{k: v for k, v in lv.items() if "store" not in k}
                for lv in rep["sweep"]["levels"]]

    assert levels(refined) == levels(dense)


@pytest.mark.slow
def test_refined_monoped_equals_the_dense_monoped(make_cfg, tmp_path):
    """The 4-D grid: multilinear fill; a noise box of unequal half-widths comes out the same."""
    common = ("model=monoped", "grid=12", "robust.boxes=[[7,0.15]]",
              "model.stiffness=[8100,5000,900,-500]")
    dense = run(make_cfg(*common), out_dir=tmp_path / "dense")
    refined = run(make_cfg(*common, "transition.refine=4"), out_dir=tmp_path / "refined")
    same_results(refined, dense)
    simulated = cache.open_group(refined["stores"]["transition"])["simulated"][...]
    assert simulated.mean() < 1


def test_refine_must_be_a_power_of_two(make_cfg, tmp_path):
    with pytest.raises(ConfigError, match="transition.refine"):
        run(make_cfg("model=slip", "grid=20", "transition.refine=6"), out_dir=tmp_path)


def test_the_default_refines_grids_of_1600_nodes_per_axis_and_no_smaller(make_cfg):
    """transition.refine: null is k = 64 from 1600 nodes on every axis and the dense map
    below (whose key is the one it always had: refine=0 names the same store); an explicit k
    or 0 wins at any grid (the key follows what is computed, not how it was asked for)."""
    import dataclasses

    from pipeline.engine.plan import resolve_plan
    from pipeline.stages.transition.refine import AUTO_K, AUTO_MIN_NODES
    from pipeline.stages.transition.store import refine_settings, transition_ref

    auto = resolve_plan(make_cfg("model=nslip", "grid=800")).main[0]
    dense = resolve_plan(make_cfg("model=nslip", "grid=800", "transition.refine=0")).main[0]
    assert auto.transition.refine is None and dense.transition.refine == 0

    def spec(base, n, k="same", **axes):
        out = base.on_grid({a.name: axes.get(a.name, n) for a in base.axes})
        if k != "same":
            out = dataclasses.replace(out, transition=dataclasses.replace(out.transition,
                                                                          refine=k))
        return out

    assert (AUTO_K, AUTO_MIN_NODES) == (64, 1600)
    assert refine_settings(auto) is None and refine_settings(spec(auto, 1599)) is None
    assert transition_ref(auto) == transition_ref(dense)
    assert refine_settings(spec(auto, 1600)).k == 64
    assert transition_ref(spec(auto, 1600)) == transition_ref(spec(dense, 1600, 64))
    assert transition_ref(spec(auto, 1600)) != transition_ref(spec(dense, 1600, 32))
    assert refine_settings(spec(dense, 1600)) is None
    assert refine_settings(spec(dense, 200, 8)).k == 8
    assert refine_settings(spec(auto, 1600, alpha=1000)) is None  # one axis below: dense


@pytest.mark.parametrize("array", ["simulated", "fill_error", "next_state"])
def test_a_damaged_chunk_of_a_refined_store_is_refined_again(make_cfg, tmp_path, array):
    """A chunk's refinement depends on the model alone: the damaged chunk is redone and the
    store comes back bit for bit."""
    cfg = ("model=slip", "grid=129", "transition.chunk_points=1024", "robust.eta_deg=[5]",
           "transition.refine=8")
    first = run(make_cfg(*cfg), out_dir=tmp_path / "first")
    url = first["stores"]["transition"]
    before = {k: cache.open_group(url)[k][...]
              for k in ("next_state", "outcome", "simulated", "fill_error")}
    victim = sorted(p for p in (Path(url) / array / "c").rglob("*") if p.is_file())[1]
    data = bytearray(victim.read_bytes())
    data[10] ^= 0x40
    victim.write_bytes(bytes(data))
    assert cache.verify_group(url)
    again = run(make_cfg(*cfg), out_dir=tmp_path / "again")
    st = again["stages"]["transition"]
    assert st["why"] == "recomputing 1 corrupt chunks (checksums)" and st["chunks_computed"] == 1
    assert not cache.verify_group(url)
    for k, v in before.items():
        assert np.array_equal(cache.open_group(url)[k][...], v, equal_nan=True), k
    same_results(again, first)
