"""End-to-end runs on tiny grids: report contract, store layout, cache reuse, multirun."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from models import monoped
from pipeline.engine.plan import resolve
from pipeline.report.text import num
from pipeline.run import run
from pipeline.stages.transition.store import PROGRESS, transition_ref
from pipeline.stores import cache
from tests.conftest import model_version, run_cli

REPORT_KEYS = {"model", "grid", "energy_J", "stores", "counts", "robust", "thresholds",
               "hypervolume", "timings_s", "paper"}


@pytest.fixture(scope="module")
def slip_run(tmp_path_factory):
    """One tiny SLIP run shared by the tests below (its own store root and run dir)."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF

    tmp = tmp_path_factory.mktemp("slip")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            "model=slip", "grid=40", "transition.chunk_points=300", f"store.root={tmp / 'cache'}",
            "cluster.processes=false", "progress=false"])
    rep = run(cfg, out_dir=tmp / "run")
    return cfg, rep, tmp


def test_report_contract(slip_run):
    cfg, rep, tmp = slip_run
    assert REPORT_KEYS <= rep.keys()
    on_disk = json.loads((tmp / "run" / "report.json").read_text())
    assert on_disk["counts"] == rep["counts"]
    assert (tmp / "run" / "report.md").read_text().startswith("# slip")
    assert (tmp / "run" / "fig_slipT.png").stat().st_size > 10_000
    assert rep["grid"] == {"s": 40, "alpha": 40}
    c = rep["counts"]
    assert set(c) == {"Q", "Q_feas", "Q_N", "Q_V", "S", "S_N", "S_V"}
    assert c["Q"] == 1600 and c["S"] == 40
    assert c["Q"] >= c["Q_feas"] >= c["Q_N"] >= c["Q_V"] > 0 and c["S"] >= c["S_N"] >= c["S_V"] > 0
    assert rep["hypervolume"] == pytest.approx(c["Q_V"] / c["Q"])
    rows = {(r["mode"], r["eta"]): r for r in rep["robust"]}
    assert len(rows) == 18 and {m for m, _ in rows} == {"invariant", "one_step"}
    assert rows[("one_step", 0.0)]["Q_R"] == c["Q_V"]  # Q_R(0) = Q_V in one_step mode
    for mode in ("invariant", "one_step"):
        sizes = [rows[(mode, e)]["Q_R"] for e in (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)]
        assert sizes == sorted(sizes, reverse=True)
        th = rep["thresholds"][mode]
        spacing = 80 / 39
        assert th["first_empty"] == pytest.approx(th["last_nonempty"] + spacing)
        # the threshold separates the configured levels: non-empty up to it, empty beyond
        for (m, _), r in rows.items():
            if m == mode:
                assert (r["Q_R"] > 0) == (r["half_width"] * spacing <= th["last_nonempty"] + 1e-9)
    assert rep["thresholds"]["invariant"]["last_nonempty"] <= rep["thresholds"][
        "one_step"]["last_nonempty"]
    assert rep["paper"]["ours"]["Q_V"] == c["Q_V"]
    assert rep["stages"]["transition"]["action"] == "computed"
    assert rep["paper"]["published"]["Q_R_empty_above_deg"] == 10.75


def test_store_layout_opens_with_xarray(slip_run):
    cfg, rep, tmp = slip_run
    ds = xr.open_zarr(rep["stores"]["transition"])
    assert ds["next_state"].dims == ("s", "alpha", "state_dim")
    assert ds["outcome"].dims == ("s", "alpha") and ds["outcome"].dtype == np.int8
    assert ds["alpha"].attrs["units"] == "rad"
    np.testing.assert_allclose(ds["alpha"].values, np.deg2rad(np.linspace(-10, 70, 40)))
    assert ds.attrs["complete"] is True and ds.attrs["key"] == transition_ref(resolve(cfg)).key
    assert ds.attrs["content"]["model"] == "slip" and "numba" in ds.attrs["versions"]
    assert ds.attrs["content"]["params"]["energy"] == 1860.0  # numbers stay numbers
    assert ds.attrs["template_complete"] is True
    assert ds.attrs["config"]["grid"] == 40
    ok = ds["outcome"].values == 0
    assert np.isfinite(ds["next_state"].values[ok]).all()
    assert np.isnan(ds["next_state"].values[~ok]).all()
    assert "chunk_complete" not in ds.variables  # bookkeeping: in _progress/, not data
    assert cache.open_group(rep["stores"]["transition"])[PROGRESS][...].all()
    codecs = {n: json.loads((Path(rep["stores"]["transition"]) / n / "zarr.json").read_text())
              ["codecs"] for n in ("next_state", "outcome")}
    assert {"name": "zstd", "configuration": {"level": 3, "checksum": False}} in codecs[
        "next_state"]
    blosc = next(c for c in codecs["outcome"] if c["name"] == "blosc")["configuration"]
    assert blosc["shuffle"] == "bitshuffle" and blosc["cname"] == "zstd"
    viable = xr.open_zarr(rep["stores"]["viable"])
    assert int(viable["Q_V"].sum()) == rep["counts"]["Q_V"]
    assert viable["S_V"].dims == ("s",)


def test_rerun_reuses_and_force_recomputes(slip_run):
    cfg, rep, tmp = slip_run
    again = run(cfg, out_dir=tmp / "run2")
    assert again["stages"]["transition"]["action"] == "reused"
    assert again["stages"]["viable"]["action"] == "reused"
    assert again["stages"]["robust"]["action"] == "reused"
    assert again["robust"] == rep["robust"] and again["thresholds"] == rep["thresholds"]
    assert again["stages"]["figures"]["action"] == "reused"  # figures are cached too
    for name in ("fig_slipT.png", "fig_setsize.png", "fig_bifurcation.png"):
        assert (tmp / "run2" / name).read_bytes() == (tmp / "run" / name).read_bytes()
    assert again["counts"] == rep["counts"]
    cfg.force = True
    forced = run(cfg, out_dir=tmp / "run3")
    cfg.force = False
    assert forced["stages"]["transition"]["action"] == "computed"
    assert forced["stages"]["transition"]["why"] == "force=true"
    assert forced["counts"] == rep["counts"]


def test_key_changes_with_content_only(make_cfg):
    base = transition_ref(resolve(make_cfg("model=slip", "grid=40"))).key
    assert transition_ref(resolve(make_cfg("model=slip", "grid=40",
                                           "transition.chunk_points=7"))).key == base
    assert transition_ref(resolve(make_cfg("model=slip", "grid=40", "figures.dpi=50"))).key == base
    assert transition_ref(resolve(make_cfg("model=slip", "model.axes.s.n=40",
                                           "model.axes.alpha.n=40", "grid=9"))).key == base
    for other in (["model=nslip", "grid=40"], ["model=slip", "grid=41"],
                  ["model=slip", "grid=40", "model.stiffness=9000"],
                  ["model=slip", "grid=40", "model.axes.alpha.hi=60"],
                  ["model=slip", "grid=40", "transition.tol=1e-9"]):
        assert transition_ref(resolve(make_cfg(*other))).key != base


def test_kernel_version_is_part_of_the_key(make_cfg):
    from models import slip

    spec = resolve(make_cfg("model=slip", "grid=40"))
    before = transition_ref(spec).key
    with model_version(slip, slip.MODEL.version + "-changed"):
        assert transition_ref(spec).key != before
    assert transition_ref(spec).key == before


def test_store_killed_while_its_template_was_written_starts_over(make_cfg, tmp_path):
    cfg = make_cfg("model=slip", "grid=20")
    spec = resolve(cfg)
    ref = transition_ref(spec)
    # what a kill right after the group's attributes were written leaves behind
    cache.create_group(ref, {"chunk": [20, 20]}, replace=False)
    rep = run(cfg, out_dir=tmp_path / "run")
    assert rep["stages"]["transition"]["why"].startswith("a run was killed while creating")
    assert cache.is_complete(ref.url) and rep["counts"]["Q_V"] > 0


def test_downstream_refuses_incomplete_store(make_cfg, tmp_path):
    from pipeline.algorithms.grid import Grid
    from pipeline.execution.map_blocks import MapBlocks

    cfg = make_cfg("model=slip", "grid=20")
    spec = resolve(cfg)
    ref = transition_ref(spec)
    run(cfg, out_dir=tmp_path / "run")
    cache.open_group(ref.url, mode="r+").attrs["complete"] = False
    with pytest.raises(RuntimeError, match="incomplete"):
        MapBlocks(ref, Grid(spec.axes), spec.blocks.points, lambda: None)


def test_override_of_physical_parameter_changes_the_map(make_cfg, tmp_path):
    a = run(make_cfg("model=slip", "grid=30"), out_dir=tmp_path / "a")
    b = run(make_cfg("model=slip", "grid=30", "model.energy=2000"), out_dir=tmp_path / "b")
    assert a["stores"]["transition"] != b["stores"]["transition"]
    assert b["energy_J"] == 2000.0 and a["counts"] != b["counts"]


@pytest.mark.slow
@pytest.mark.soak  # CI: tests/test_cluster.py (a multirun shares a cluster and a cache)
def test_multirun_shares_one_cache(tmp_path):
    args = ("-m", "model=slip,nslip", "grid=24", f"store.root={tmp_path / 'cache'}",
            f"hydra.sweep.dir={tmp_path / 'sweep'}")
    first = run_cli(*args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    stores = sorted(p.name.split("-")[0] for p in (tmp_path / "cache" / "transition").iterdir())
    assert stores == ["nslip", "slip"]
    reports = sorted((tmp_path / "sweep").glob("*/report.json"))
    assert [json.loads(p.read_text())["model"] for p in reports] == ["slip", "nslip"]
    log = first.stdout.splitlines()
    assert sum("stage transition [" in ln and "]: computed" in ln for ln in log) == 2
    assert sum("stage viable [" in ln and "]: computed" in ln for ln in log) == 2
    assert sum("dashboard http://" in ln for ln in log) == 2
    assert not [ln for ln in log if "[distributed." in ln], "Dask's INFO lines leak into the log"
    second = run_cli(*args, cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    # transition, viable, robust and figures of both models
    # per model: transition, viable, robust, bifurcation, figures
    assert second.stdout.count("]: reused in") == 10, second.stdout


def _run_in_daemon(cfg_yaml: str, out: str, queue) -> None:
    from omegaconf import OmegaConf

    try:
        rep = run(OmegaConf.create(cfg_yaml), out_dir=out)
        queue.put(("ok", rep["counts"]["Q_V"]))
    except BaseException as exc:  # report anything, including daemonic-process errors
        queue.put(("error", repr(exc)))


@pytest.mark.slow
def test_runs_inside_a_daemonic_process(make_cfg, tmp_path):
    """A Hydra launcher may run jobs in daemonic processes, which may not start children."""
    import multiprocessing

    from omegaconf import OmegaConf

    cfg = make_cfg("model=slip", "grid=16", "cluster.processes=true")
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_run_in_daemon, daemon=True,
                       args=(OmegaConf.to_yaml(cfg), str(tmp_path / "run"), queue))
    proc.start()
    status, value = queue.get(timeout=240)
    proc.join(timeout=60)
    assert status == "ok", value
    assert value > 0


@pytest.mark.slow
def test_existing_scheduler_is_used_and_no_local_cluster_started(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                      host="127.0.0.1", dashboard_address=None) as existing:
        r = run_cli("model=slip", "grid=16", f"cluster.address={existing.scheduler_address}",
                    f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                    cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert f"dask: connected to {existing.scheduler_address} (1 workers)" in r.stdout
        assert "embedded LocalCluster" not in r.stdout
        # the tasks ran on the existing cluster's worker
        assert existing.scheduler.task_prefixes.get("write_chunk") is not None


@pytest.mark.parametrize(("setting", "tty", "ci", "expected"), [
    (None, True, None, True), (None, False, None, False), (None, True, "true", False),
    (True, False, "true", True), (False, True, None, False)])
def test_progress_bar_only_on_a_terminal_outside_ci(monkeypatch, setting, tty, ci, expected):
    import sys

    from pipeline.engine.checks import show_progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty, raising=False)
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    assert show_progress(setting) is expected


@pytest.mark.slow
def test_paper_experiment_on_a_tiny_grid(make_cfg, tmp_path):
    """+experiment=paper end to end: both models, comparison, sweep, every figure."""
    cfg = make_cfg("+experiment=paper", "grid=40", "sweep.energies_J=[1860,2500,4000]")
    rep = run(cfg, out_dir=tmp_path / "run")
    out = tmp_path / "run"
    for name in ("fig_slipT", "fig_rummelT", "fig_robustNoiseLevels",
                 "fig_robustNoiseLevels_invariant", "fig_setsize", "fig_stepdown",
                 "fig_bifurcation"):
        assert (out / f"{name}.png").stat().st_size > 10_000, name
    assert rep["models"] == ["slip", "nslip"]
    slip, nslip = rep["reports"]["slip"], rep["reports"]["nslip"]
    cmp_ = rep["comparison"]
    assert cmp_["Q_V"] == {"slip": slip["counts"]["Q_V"], "nslip": nslip["counts"]["Q_V"]}
    assert cmp_["Q_V_ratio_nslip_over_slip"] == pytest.approx(
        nslip["counts"]["Q_V"] / slip["counts"]["Q_V"])
    assert cmp_["thresholds"]["one_step"]["slip"] == slip["thresholds"]["one_step"][
        "last_nonempty"]
    assert rep["paper"]["published"]["thresholds"] == {"slip": 10.75, "nslip": 20.0}
    text = (out / "report.md").read_text()
    assert "| quantity | paper | ours |" in text and "REPRODUCTION.md" in text
    assert "Grids: slip: " in text and "{" not in text and "up to None" not in text
    # the sweep: one level per energy, sorted, and the nominal energy is the main NSLIP store
    levels = rep["sweep"]["levels"]
    assert [lv["energy_J"] for lv in levels] == [1860.0, 2500.0, 4000.0]
    assert levels[0]["store"] == nslip["stores"]["transition"]
    assert levels[0]["S_V_count"] == nslip["counts"]["S_V"]
    assert all(lv["S_R_count"] <= lv["S_V_count"] for lv in levels)
    # the bifurcation: fixed points are roots of the model, inside the alpha range
    bif = slip["bifurcation"]
    assert bif["stable_fixed_points"] > 0 and bif["max_residual"] < 1e-9
    lo, hi = bif["stable_action_range"]
    assert -10 <= lo <= hi <= 70


def test_sweep_levels_share_stores_with_single_runs(make_cfg, tmp_path):
    """A sweep level is the same cached store as a run (or multirun job) at that energy."""
    swept = run(make_cfg("model=nslip", "grid=24", "sweep.enabled=true",
                         "sweep.energies_J=[2000,2600]", "robust.eta_deg=[7.5]"),
                out_dir=tmp_path / "sweep")
    single = run(make_cfg("model=nslip", "grid=24", "model.energy=2600",
                          "robust.eta_deg=[7.5]", "robust.modes=[one_step]"),
                 out_dir=tmp_path / "single")
    level = next(lv for lv in swept["sweep"]["levels"] if lv["energy_J"] == 2600.0)
    assert level["store"] == single["stores"]["transition"]
    assert single["stages"]["transition"]["action"] == "reused"
    row = next(r for r in single["robust"] if r["mode"] == "one_step")
    assert level["S_R_count"] == row["S_R"] and level["S_V_count"] == single["counts"]["S_V"]
    assert (tmp_path / "sweep" / "fig_stepdown.png").stat().st_size > 10_000


@pytest.mark.slow
def test_mixed_boxes_in_one_run_equal_each_box_alone(make_cfg, tmp_path):
    """Boxes of equal half-widths come from the margin (several at once), the others are
    fixed points warm-started from a box they contain (here a chain: (0, 1) -> (0, 2) ->
    (0, 3), and (1, 2) from (1, 1) or (0, 2)): every Q_R equals the box's own greatest fixed
    point from Q_V, computed here in memory."""
    from pipeline.algorithms.blocks import LocalExecutor
    from pipeline.execution.map_blocks import read_corners
    from pipeline.stages.robust.algorithm import robust_blocks

    boxes = [[5, 0.12], [0, 0.12], [0, 0.23], [5, 0.23], [0, 0.34]]
    cfg = make_cfg("model=monoped", "grid=10", "model.stiffness=[8100,5000,900,-500]",
                   "robust.eta_deg=[]", f"robust.boxes={boxes}")
    rep, grid = run(cfg, out_dir=tmp_path / "run"), resolve(cfg).grid
    q_v = zarr.open_group(rep["stores"]["viable"], mode="r")["Q_V"][...]
    corners = read_corners(slice(None), rep["stores"]["transition"],
                           [a.si_values() for a in grid.state_axes])
    rows = [slice(0, grid.shape[0])]
    sizes = {}
    for r in rep["robust"]:
        (cold,), _, _ = robust_blocks(LocalExecutor(), rows, [corners], [q_v], [q_v],
                                      tuple(r["half_widths"]), grid.n_state, r["mode"])
        stored = zarr.open_group(r["store"], mode="r")["Q_R"][...]
        assert np.array_equal(stored, cold), (r["mode"], r["half_widths"])
        sizes[(r["mode"], tuple(r["half_widths"]))] = int(cold.sum())
    # the warm chain is not trivial: non-empty sets below Q_V, warm-started from non-empty ones
    assert 0 < sizes[("one_step", (0, 3))] < sizes[("one_step", (0, 2))] \
        < sizes[("one_step", (0, 1))] < q_v.sum()
    assert sizes[("invariant", (0, 2))] > 0 and sizes[("one_step", (1, 1))] > 0


@pytest.mark.slow
def test_monoped_runs_through_the_pipeline(make_cfg, tmp_path):
    """The 4-D monoped: same fan-out and stores, 2-D conservative lookup, a noise box (the
    paper's optimum: the baseline has no viable pair on a grid this coarse)."""
    rep = run(make_cfg("model=monoped", "grid=8", "robust.boxes=[[7,0.15]]",
                       "model.stiffness=[8100,5000,900,-500]"), out_dir=tmp_path / "run")
    assert rep["grid"] == {"y": 8, "xdot": 8, "alpha": 8, "lambda": 8}
    c = rep["counts"]
    assert c["Q"] == 8**4 and c["S"] == 64 and 0 < c["Q_V"] < c["Q_N"]
    assert rep["hypervolume"] == pytest.approx(c["Q_V"] / c["Q"])
    assert set(rep["outcomes"]) == {"ok", "infeasible", "fall", "reversal", "knee_flip"}
    assert sum(rep["outcomes"].values()) == pytest.approx(1.0)
    assert rep["outcomes"]["infeasible"] == pytest.approx(1 / 8)  # the y = l0 row
    rows = {r["mode"]: r for r in rep["robust"]}
    # spacings 45/7 = 6.43 deg and 1/7 = 0.143: one node to each side on both axes
    assert rows["one_step"]["eta"] == [7.0, 0.15] and rows["one_step"]["half_widths"] == [1, 1]
    assert rows["invariant"]["Q_R"] <= rows["one_step"]["Q_R"] <= c["Q_V"]
    ds = xr.open_zarr(rep["stores"]["transition"])
    assert ds["next_state"].dims == ("y", "xdot", "alpha", "lambda", "state_dim")
    assert ds["diag_failure_cause"].attrs["units"] == "code"
    # the store names the model's own outcome codes (the monoped's code 4 too)
    assert ds["outcome"].attrs["codes"] == {"0": "ok", "1": "infeasible", "2": "fall",
                                            "3": "reversal", "4": "knee_flip"}
    # diagnostics from the same simulation, stored beside the map and summarised
    td = ds["diag_touchdown_angle_error"].values
    assert np.isfinite(td[ds["outcome"].values == 0]).all()
    d = rep["diagnostics"]
    assert set(d) == set(monoped.DIAGNOSTICS)
    assert d["touchdown_angle_error"]["unit"] == "rad"
    assert d["touchdown_angle_error"]["all"]["max_abs"] == pytest.approx(np.nanmax(np.abs(td)))
    assert d["touchdown_angle_error"]["tolerance"] == pytest.approx(np.radians(1.0))
    by_y = d["touchdown_angle_error"]["by_y"]
    assert [r["y"] for r in by_y] == pytest.approx(list(np.linspace(0.85, 1.75, 8)))
    assert by_y[0]["points"] == 0  # the infeasible row never touches down
    ok_ratio = ds["diag_max_friction_ratio"].values[ok := ds["outcome"].values == 0]
    assert d["max_friction_ratio"]["ok"]["points"] == np.isfinite(ok_ratio).sum() > 0
    q_v = xr.open_zarr(rep["stores"]["viable"])["Q_V"].values
    assert d["contacts"]["Q_V"]["points"] == q_v.sum() == c["Q_V"]
    causes = d["failure_cause"]["all"]
    assert sum(causes.values()) == pytest.approx(1.0) and causes["none"] == pytest.approx(
        rep["outcomes"]["ok"] + rep["outcomes"]["infeasible"])
    assert d["apex_unsettled"]["ok"]["share"] == pytest.approx(
        ds["diag_apex_unsettled"].values[ok].mean())
    assert rep["switches"]["contact"] == "coulomb" and rep["switches"]["max_slide"] == 0.1
    assert rep["switches"]["flight_control"] == "computed_torque"
    text = (tmp_path / "run" / "report.md").read_text()
    assert "## Model switches" in text and "contact = coulomb" in text
    assert "| touchdown_angle_error | rad |" in text and "failure_cause (share" in text
    assert ds["lambda"].attrs["units"] == "1" and ds["alpha"].attrs["units"] == "rad"
    ok = ds["outcome"].values == 0
    assert np.isfinite(ds["next_state"].values[ok]).all()


@pytest.mark.slow
def test_monoped_paper_experiment_on_a_tiny_grid(make_cfg, tmp_path):
    """+experiment=monoped_paper: two designs of one model, keyed by their labels."""
    split = "switches.variants.split_10x10x40x40.grid_split"
    cfg = make_cfg("+experiment=monoped_paper", "grid=6", "resolution.grids=[4,6]",
                   "operating_point.samples=5", "operating_point.inset_points=7",
                   f"{split}.y=4", f"{split}.xdot=4", f"{split}.alpha=9", f"{split}.lambda=9")
    rep = run(cfg, out_dir=tmp_path / "run")
    out = tmp_path / "run"
    assert rep["models"] == ["baseline", "optimum"]
    base, opt = rep["reports"]["baseline"], rep["reports"]["optimum"]
    assert list(base["params"]["stiffness"]) == [8000.0, 0.0, 0.0, 0.0]
    assert list(opt["params"]["stiffness"]) == [8100.0, 5000.0, 900.0, -500.0]
    assert base["stores"]["transition"] != opt["stores"]["transition"]  # no collision
    for label, rep_ in (("baseline", base), ("optimum", opt)):
        assert json.loads((out / label / "report.json").read_text())["stores"] == rep_["stores"]
        assert rep["comparison"][label]["hypervolume"] == rep_["counts"]["Q_V"] / 6**4
    assert rep["comparison"]["baseline"]["published_hypervolume"] == 0.08
    assert rep["comparison"]["optimum"]["published_hypervolume"] == 0.23
    # the operating point: a fixed-point action of the model, and the noisy samples counted
    for rep_ in (base, opt):
        op = rep_["operating_point"]
        # (the baseline's 6^4 grid has no ok action at [1, 1] to start the root finding from)
        assert op["state"] == [1.0, 1.0]
        if rep_ is not opt and op["fixed_action"] is None:
            assert op["noise"]["within_eta"]["samples"] == 0  # nothing to sample around
            continue
        assert op["residual"] < 1e-9
        assert op["noise"]["within_eta"]["samples"] == 5
        assert op["noise"]["eta_to_2eta"]["successor_in_S_V"] <= op["noise"]["eta_to_2eta"]["ok"]
    # the resolution study: refined maps (resolution.refine=8), the main runs' Q_V
    res = rep["resolution"]
    assert res["grids"] == [4, 6]
    assert res["hypervolume"]["baseline"][1] == rep["comparison"]["baseline"]["hypervolume"]
    assert res["stores"]["optimum"][1] != opt["stores"]["viable"]
    assert np.array_equal(cache.open_group(res["stores"]["optimum"][1])["Q_V"][...],
                          cache.open_group(opt["stores"]["viable"])["Q_V"][...])
    assert set(res["limit"]) == {"baseline", "optimum"}  # two grids: no limit
    assert res["limit"]["optimum"]["limit"] is None
    assert (out / "fig_monokernel.png").stat().st_size > 20_000
    # the switch study: both designs under each reading, the default row the main runs
    study = rep["switch_study"]
    assert list(study["rows"]) == ["default", "friction_1.0", "friction_0.6", "no_slide_limit",
                                   "pd_flight_control", "split_10x10x40x40",
                                   "no_slip_unilateral", "no_slip_bilateral", "earlier_reading"]
    rows = study["rows"]
    for label in ("baseline", "optimum"):
        assert rows["default"][label]["hypervolume"] == rep["comparison"][label]["hypervolume"]
        assert rows["split_10x10x40x40"][label]["grid"] == {"y": 4, "xdot": 4, "alpha": 9,
                                                             "lambda": 9}
        for row in (r[label] for r in rows.values()):
            assert sum(row["outcomes"].values()) == pytest.approx(1.0)
            assert sum(row["codes"]["failure_cause"].values()) <= 1.0
        # the slide limit only removes; the complete contact's rows have none of the no-slip
        # readings' contact rules among their failure causes
        assert (rows["default"][label]["outcomes"]["ok"]
                <= rows["no_slide_limit"][label]["outcomes"]["ok"])
        for name in ("default", "friction_1.0", "friction_0.6", "no_slide_limit"):
            causes = rows[name][label]["codes"]["failure_cause"]
            assert not {"slip", "pulling_impulse", "liftoff_blocked"} & set(causes), name
    assert rows["no_slip_unilateral"]["baseline"]["store"] != rows["default"]["baseline"]["store"]
    hv = rows["split_10x10x40x40"]
    if hv["baseline"]["hypervolume"]:
        assert hv["optimum"]["ratio"] == pytest.approx(
            hv["optimum"]["hypervolume"] / hv["baseline"]["hypervolume"])
    text = (out / "report.md").read_text()
    assert "| baseline |" in text and "Resolution study" in text
    assert "Switch study" in text and "| friction_0.6 | friction_mu: 0.6 |" in text
    # what the designs ask of the hardware, from their diagnostics over Q_V
    assert "## What the designs ask of the hardware" in text
    q_v = opt["diagnostics"]["max_friction_ratio"]["Q_V"]
    assert f"| optimum | {num(q_v['median_abs'])} / {num(q_v['max_abs'])} |" in text


@pytest.mark.slow
def test_single_monoped_run_reports_its_operating_point(make_cfg, tmp_path):
    rep = run(make_cfg("model=monoped", "grid=6", "operating_point.samples=3",
                       "operating_point.inset_points=5"), out_dir=tmp_path / "run")
    assert rep["paper"]["published"]["hypervolume"] == 0.08  # the paper's baseline design
    assert rep["operating_point"]["fixed_action_units"] == ["deg", "1"]
    assert (tmp_path / "run" / "fig_monokernel.png").exists()


def test_report_md_holds_every_number_of_report_json(slip_run):
    """report.md is complete: every robust level (requested and applied noise, both set
    sizes), each mode's threshold, the bifurcation, and each published value beside ours."""
    _, rep, tmp = slip_run
    text = (tmp / "run" / "report.md").read_text()
    emptied = set()  # after a mode's first empty level, the rest are named in one line
    for row in rep["robust"]:
        if row["Q_R"] == row["S_R"] == 0 and row["mode"] in emptied:
            line = text.split("Empty at every larger level computed (not listed): ")[1]
            assert f"{row['eta']:g}" in line.split(row["mode"] + ": ")[1].split(";")[0]
            continue
        if row["Q_R"] == row["S_R"] == 0:
            emptied.add(row["mode"])
        assert (f"| {row['mode']} | {row['eta']:g} deg | {row['eta_applied']:.2f} deg | "
                f"{row['Q_R']} | {row['Q_R/Q']:.4f} | {row['S_R']} | ") in text
    for mode, th in rep["thresholds"].items():
        assert f"* {mode}: {th['last_nonempty']:.2f} deg" in text
    assert f"{rep['bifurcation']['fixed_points']} fixed points" in text
    ours = rep["paper"]["ours"]["Q_R_empty_above_deg"]
    assert f"| Q_R empty above (one_step) [deg] | 10.75 | {ours:.2f} (invariant: " in text
    assert "None" not in text and "{" not in text


def test_report_md_of_a_map_without_fixed_points(slip_run):
    """A grid with no limit cycle (bifurcation: 0 fixed points, no residual) still writes
    report.md (it failed formatting None)."""
    import copy

    from pipeline.config import registry
    from pipeline.report.model import markdown

    rep = copy.deepcopy(slip_run[1])
    rep["bifurcation"] = {"stable_action_range": None, "fixed_points": 0,
                          "state": {"name": "s", "unit": "1"},
                          "action": {"name": "alpha", "unit": "deg"},
                          "stable_fixed_points": 0, "max_residual": None, "basin_points": 0,
                          "basin_grid": [0, 0]}
    assert ("0 fixed points of the passive map (P(s*, alpha) = s*, one per alpha node and "
            "root), 0 of them stable\n") in markdown(rep, stages=registry.stages())
