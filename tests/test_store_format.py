"""The stores describe themselves to a plain ``xr.open_zarr(url)``, without this package: no
bookkeeping among the data (the chunk flags are in ``_progress/``), a string ``units`` and a
``long_name`` on every variable and coordinate, the state components named by ``state_dim``,
and each angle axis in degrees beside its radians (``alpha_deg`` beside ``alpha``). The
flags in their subgroup still resume an incomplete store and are checked by ``verify``."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline.api import open_store
from pipeline.run import run
from pipeline.stages.transition.store import PROGRESS
from pipeline.stores import cache
from tests.conftest import run_cli

SLIP = ("model=slip", "grid=12", "robust.eta_deg=[0,10]", "transition.chunk_points=40",
        "figures.dpi=30")
MONOPED = ("model=monoped", "grid=4", "figures.dpi=30")


def _stores(rep: dict) -> dict[str, str]:
    """Every store of a run: transition, viable, the margins, each robust level."""
    out = dict(rep["stores"])
    out.update({f"robust {row['mode']} {row.get('eta_deg', row.get('eta'))}": row["store"]
                for row in rep["robust"]})
    return out


@pytest.fixture(scope="module")
def slip_run(tmp_path_factory):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF

    tmp = tmp_path_factory.mktemp("format")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            *SLIP, f"store.root={tmp / 'cache'}", "cluster.processes=false", "progress=false"])
    return tmp, run(cfg, out_dir=tmp / "run")


def _open(url: str) -> xr.Dataset:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. zarr's warning on a dtype without a v3 spec
        return xr.open_zarr(url)


def assert_self_describing(url: str, state_names: list[str]) -> xr.Dataset:
    ds = _open(url)
    assert not [v for v in ds.variables if "chunk_complete" in v or v.startswith("_")], url
    for name in ds.variables:
        attrs = ds[name].attrs
        assert isinstance(attrs.get("units"), str), (url, name, attrs.get("units"))
        assert isinstance(attrs.get("long_name"), str) and attrs["long_name"], (url, name)
    for name in ds.dims:
        c = ds[name]
        if c.attrs.get("units") == "rad":  # every angle axis: its degrees beside it
            deg = ds.coords[f"{name}_deg"]
            assert deg.dims == (name,) and deg.attrs["units"] == "deg"
            np.testing.assert_array_equal(deg.values, np.degrees(c.values))
    if "state_dim" in ds.dims:
        assert "state_dim" in ds.coords
        assert [str(s) for s in ds.state_dim.values] == state_names
    return ds


def test_every_slip_store_describes_itself(slip_run):
    _, rep = slip_run
    stores = _stores(rep)
    assert {"transition", "viable", "threshold_invariant", "threshold_one_step",
            "bifurcation"} <= set(stores)
    assert len(stores) == 5 + 4  # two modes x two levels
    for url in stores.values():
        ds = assert_self_describing(url, ["s"])
        if "alpha" in ds.dims:
            assert "alpha_deg" in ds.coords
            np.testing.assert_allclose(ds.alpha_deg.values, np.linspace(-10, 70, 12))
    t = _open(stores["transition"])
    assert t.next_state.dims == ("s", "alpha", "state_dim")
    assert t.next_state.attrs["units"] == "1" and t.next_state.attrs["units_per_component"] == [
        "1"]
    assert t.outcome.attrs["codes"]["0"] == "ok"
    assert t.outcome.attrs["flag_meanings"].split()[:4] == ["ok", "infeasible", "fall",
                                                           "reversal"]
    assert t.alpha.attrs["long_name"] == "angle of attack"
    # xarray's own plot labels from the store alone
    import matplotlib.pyplot as plt

    mesh = t.next_state.sel(state_dim="s").plot(x="alpha_deg", y="s")
    assert mesh.colorbar.ax.get_ylabel() == "state at the next apex [1]"
    assert mesh.axes.get_xlabel() == "angle of attack [deg]"
    plt.close("all")


def test_open_store_is_the_plain_open(slip_run):
    """The API adds nothing to a store that labels itself."""
    _, rep = slip_run
    for url in _stores(rep).values():
        xr.testing.assert_identical(open_store(url), _open(url))


def test_monoped_store_names_two_components_of_different_units(make_cfg, tmp_path):
    rep = run(make_cfg(*MONOPED), out_dir=tmp_path / "run")
    stores = _stores(rep)
    for url in stores.values():
        assert_self_describing(url, ["y", "xdot"])
    t = _open(stores["transition"])
    assert t.next_state.attrs["units"] == "m, m/s"
    assert t.next_state.attrs["units_per_component"] == ["m", "m/s"]
    assert "alpha_deg" in t.coords and "lambda_deg" not in t.coords  # lambda is no angle
    assert t.y.attrs["units"] == "m" and t.xdot.attrs["units"] == "m/s"
    assert all(isinstance(t[v].attrs["units"], str) for v in t.data_vars if v.startswith("diag_"))


def test_an_incomplete_store_resumes_only_its_missing_chunks(slip_run, make_cfg, tmp_path):
    """A store left as a killed run leaves it (flags unset, those chunks' data gone) is
    resumed from the flags in _progress/: only those chunks are computed, to the same map."""
    base, rep = slip_run
    root = tmp_path / "cache"
    shutil.copytree(base / "cache", root)
    url = str(root / rep["stores"]["transition"].split("/cache/", 1)[1])
    before = _open(url).load()
    group = cache.open_group(url, mode="r+")
    flags = group[PROGRESS]
    total = flags.size
    lost = [(0, 0), (1, 1)]
    group.attrs["complete"] = False
    for index in lost:
        flags[index] = 0
        for name in ("outcome", "next_state"):
            key = group[name].metadata.encode_chunk_key(index + (0,) * (name == "next_state"))
            (root / url.split("/cache/", 1)[1] / name / key).unlink()
    again = run(make_cfg(*SLIP, "robust.eta_deg=[]", "robust.threshold=false"),
                out_dir=tmp_path / "run")
    st = again["stages"]["transition"]
    assert st["why"] == f"resumed an incomplete store: {len(lost)} of {total} chunks missing"
    assert st["chunks_computed"] == len(lost) < total
    assert cache.is_complete(url) and cache.open_group(url)[PROGRESS][...].all()
    xr.testing.assert_identical(_open(url).load(), before)


def test_verify_checks_every_store_and_the_flags(slip_run, tmp_path):
    base, rep = slip_run
    ok = run_cli("verify", f"store.root={base / 'cache'}", cwd=tmp_path)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    n = len(_stores(rep))
    assert f"{n} stores: {n} ok, 0 corrupt, 0 incomplete" in ok.stdout, ok.stdout
    root = tmp_path / "cache"  # a damaged flag (not data) is found too
    shutil.copytree(base / "cache", root)
    url = root / rep["stores"]["transition"].split("/cache/", 1)[1]
    flag = next(p for p in (url / PROGRESS / "c").rglob("*") if p.is_file())
    data = bytearray(flag.read_bytes())
    data[-1] ^= 0x40  # the checksum: the chunk no longer decodes
    flag.write_bytes(bytes(data))
    bad = run_cli("verify", f"store.root={root}", cwd=tmp_path)
    assert bad.returncode == 1, bad.stdout + bad.stderr
    (line,) = [ln for ln in bad.stdout.splitlines() if ln.startswith("CORRUPT")]
    assert str(url) in line and "template" in line, line


def test_open_store_labels_a_store_of_the_previous_layout(tmp_path):
    """A store written before the stores labelled themselves (flags among the data, a list
    of units, no long_name) opens through the API as the stores now look."""
    url = str(tmp_path / "old.zarr")
    g = zarr.open_group(url, mode="w", zarr_format=3)
    alpha = np.radians(np.linspace(-10, 70, 5))
    for name, values, attrs in (("s", np.linspace(0, 1, 3), {"units": "1", "role": "state"}),
                                ("alpha", alpha, {"units": "rad", "role": "action"})):
        g.create_array(name, data=values, dimension_names=[name]).attrs.update(attrs)
    g.create_array("next_state", data=np.zeros((3, 5, 1)),
                   dimension_names=["s", "alpha", "state_dim"]).attrs.update(
        {"description": "state at the next apex", "state_names": ["s"], "units": ["1"]})
    g.create_array("outcome", data=np.zeros((3, 5), "int8"), dimension_names=["s", "alpha"])
    g.create_array("chunk_complete", data=np.ones((1, 1), "int8"),
                   dimension_names=["chunk_s", "chunk_alpha"])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata")
        zarr.consolidate_metadata(url, zarr_format=3)
    zarr.open_group(url, mode="r+").attrs["complete"] = True
    ds = open_store(url)
    assert "chunk_complete" not in ds.variables
    assert list(ds.state_dim.values) == ["s"] and ds.next_state.attrs["units"] == "1"
    np.testing.assert_array_equal(ds.alpha_deg.values, np.degrees(alpha))
    assert all(isinstance(ds[v].attrs["units"], str) and ds[v].attrs["long_name"]
               for v in ds.variables)
