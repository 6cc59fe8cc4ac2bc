"""The parameter scan (scan.over): every point an ordinary run (the same stores, the same
numbers), one table, one figure, one Dataset; a multirun's folder opened the same way."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from pipeline import api
from pipeline.config.schema import ConfigError
from pipeline.engine.plan import resolve_plan
from pipeline.figures.scan import quantities, scan_figure
from pipeline.report.experiments import scan_markdown
from pipeline.run import run
from tests.conftest import run_cli

SMALL = ("model=slip", "grid=16", "robust.eta=[0,2.5,5,7.5,10]", "bifurcation.enabled=false",
         "figures.dpi=20")


def test_scan_points_are_the_ordinary_runs(make_cfg, tmp_path):
    """A 2 x 2 scan: each point's stores and numbers are those of the plain run with the same
    parameters (which then reuses every store), the Dataset is indexed by the swept keys."""
    rep = run(make_cfg(*SMALL, "+scan.over.stiffness=[7000,9000]",
                       "+scan.over.energy=[1800.0,1900.0]"), out_dir=tmp_path / "scan")
    scan = rep["scan"]
    assert scan["keys"] == ["stiffness", "energy"]
    assert [r["values"] for r in scan["rows"]] == [
        {"stiffness": 7000, "energy": 1800.0}, {"stiffness": 7000, "energy": 1900.0},
        {"stiffness": 9000, "energy": 1800.0}, {"stiffness": 9000, "energy": 1900.0}]
    assert (tmp_path / "scan" / "fig_scan.png").is_file()
    assert scan["figure"] == [str(tmp_path / "scan" / "fig_scan.png")]
    plain = run(make_cfg(*SMALL, "model.stiffness=9000", "model.energy=1900"),
                out_dir=tmp_path / "plain")
    row = scan["rows"][3]
    assert row["stores"]["transition"] == plain["stores"]["transition"]
    assert row["stores"]["viable"] == plain["stores"]["viable"]
    assert all(st["action"] == "reused" for k, st in plain["stages"].items()
               if k in ("transition", "viable", "robust"))
    assert (row["Q_V"], row["S_V"]) == (plain["counts"]["Q_V"], plain["counts"]["S_V"])
    for mode in ("invariant", "one_step"):
        assert row[f"threshold_{mode}"] == plain["thresholds"][mode]["last_nonempty"]
    # the points differ: a scan that ran one model four times would not
    assert len({r["stores"]["transition"] for r in scan["rows"]}) == 4
    assert len({r["Q_V"] for r in scan["rows"]}) > 1

    ds = api.open_results(tmp_path / "scan").scan
    assert dict(ds.sizes) == {"stiffness": 2, "energy": 2}
    assert ds.Q_V.dtype == np.int64
    assert int(ds.Q_V.sel(stiffness=9000, energy=1900)) == plain["counts"]["Q_V"]
    assert float(ds.Q_V_share.sel(stiffness=7000, energy=1800)) == pytest.approx(
        scan["rows"][0]["Q_V"] / scan["rows"][0]["Q"])
    assert ds.stiffness.attrs["units"] == "N/m" and ds.energy.attrs["units"] == "J"
    assert ds.threshold_one_step.attrs["units"] == "deg"
    md = (tmp_path / "scan" / "report.md").read_text()
    table = md.split("## Parameter scan")[1].split("\n## ")[0]
    assert "| stiffness [N/m] | energy [J] | Q_V |" in table
    assert sum(line.startswith("| 9000 |") for line in table.splitlines()) == 2


def test_scan_with_the_stochastic_stage(make_cfg, tmp_path):
    """One key, the stochastic stage on: its best expected steps per noise level in every row,
    equal to the plain run's, as a variable with a noise-level dimension."""
    extra = ("stochastic.enabled=true", "stochastic.levels=[[2.5],[5.0]]",
             "robust.modes=[invariant]")
    rep = run(make_cfg(*SMALL, *extra, "+scan.over.stiffness=[7000,9000,11000]"),
              out_dir=tmp_path / "scan")
    rows = rep["scan"]["rows"]
    assert list(rows[0]["best_expected_steps"]) == ["2.5", "5"]
    plain = run(make_cfg(*SMALL, *extra, "model.stiffness=11000"), out_dir=tmp_path / "p")
    assert rows[2]["best_expected_steps"] == {
        "2.5": plain["stochastic"]["levels"][0]["best"],
        "5": plain["stochastic"]["levels"][1]["best"]}
    assert math.isnan(rows[0]["threshold_one_step"])  # the mode was not computed
    ds = api.open_results(tmp_path / "scan").scan
    assert ds.best_expected_steps.dims == ("stiffness", "best_expected_steps_level")
    assert float(ds.best_expected_steps.sel(stiffness=11000.0).values[1]) == \
        plain["stochastic"]["levels"][1]["best"]
    assert "best expected steps (noise 5)" in (tmp_path / "scan" / "report.md").read_text()


def test_a_multirun_opens_as_a_scan(make_cfg, tmp_path):
    """``open_results`` on a multirun's folder: its jobs, and their numbers over the swept
    override as the scan of the same values gives them."""
    store = tmp_path / "cache"
    done = run_cli("-m", *SMALL, "model.stiffness=7000,9000", f"store.root={store}",
                   f"hydra.sweep.dir={tmp_path / 'multi'}", cwd=tmp_path, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    multi = api.open_results(tmp_path / "multi")
    assert isinstance(multi, api.Multirun) and len(multi) == 2
    by_job = multi.scan
    rep = run(make_cfg(*SMALL, "+scan.over.stiffness=[7000,9000]", store=store),
              out_dir=tmp_path / "scan")
    scanned = api.open_results(tmp_path / "scan").scan
    assert dict(by_job.sizes) == {"stiffness": 2}
    for name in ("Q_V", "S_V", "threshold_invariant", "threshold_one_step"):
        np.testing.assert_array_equal(by_job[name].values, scanned[name].values)
    assert rep["scan"]["status"]["action"] == "reused"  # the multirun made every store


@pytest.mark.parametrize(("override", "said"), [
    ("+scan.over.stiffnes=[1,2]", "scan.over.stiffnes: model 'slip' has no parameter"),
    ("+scan.over.stiffness=[]", "scan.over.stiffness: no values"),
    ("+scan.over.stiffness=[7000,7000]", "7000 given twice"),
    ("+scan.over.axes.s.n=[10,20]", "not a model parameter"),
    ("+scan.over.stiffness=[[1,2]]", "every value must be a number"),
    ("+scan.over.stiffness=[7000,-1]", "scan.over (stiffness=-1): model.stiffness"),
])
def test_bad_scans_are_refused_in_one_line(make_cfg, override, said):
    with pytest.raises(ConfigError) as err:
        resolve_plan(make_cfg(*SMALL, override))
    assert said in str(err.value) and "\n" not in str(err.value)


def test_a_scan_refuses_compare_and_optimization(make_cfg):
    with pytest.raises(ConfigError, match="varies one model"):
        resolve_plan(make_cfg("+experiment=paper", "grid=20", "+scan.over.energy=[1800]"))


def test_a_vector_component_is_scanned_alone(make_cfg):
    """``stiffness.0`` varies k_v of the monoped's stiffness vector and nothing else."""
    plan = resolve_plan(make_cfg("model=monoped", "grid=4", "+scan.over.stiffness.0=[6000,9000]"))
    assert list(plan.scan_axes) == ["stiffness.0"]
    assert [spec.params.stiffness for _, spec in plan.scan] == [
        (6000.0, 0.0, 0.0, 0.0), (9000.0, 0.0, 0.0, 0.0)]
    assert len(plan.all) == 3  # the main run and the two points, planned in one graph


def _section(keys: dict[str, list], rows: list[dict]) -> dict:
    return {"model": "toy", "keys": list(keys), "values": keys, "units": {"k": "N/m"},
            "threshold_unit": "deg", "rows": rows, "figure": None}


def _row(values: dict, q: int) -> dict:
    return {"values": values, "Q_V": q, "S_V": q // 2, "Q": 100, "S": 10, "Q_V/Q": q / 100,
            "S_V/S": q / 20, "threshold_invariant": float(q % 3), "threshold_one_step": 2.0,
            "stores": {}}


def test_the_figure_and_table_of_one_and_two_keys():
    """One key: lines over the values (words placed in order); two keys: one map per quantity;
    three keys: the table only, saying so."""
    one = _section({"k": [3.0, 1.0, 2.0]}, [_row({"k": v}, q) for v, q in
                                             ((3.0, 30), (1.0, 10), (2.0, 20))])
    fig = scan_figure(one, 7.16)
    lines = fig.axes[0].get_lines()
    np.testing.assert_array_equal(lines[0].get_xdata(), [1.0, 2.0, 3.0])  # sorted by value
    np.testing.assert_allclose(lines[0].get_ydata(), [0.1, 0.2, 0.3])
    assert fig.axes[0].get_xlabel() == "k [N/m]"
    words = _section({"contact": ["coulomb", "unilateral"]},
                     [_row({"contact": "coulomb"}, 5), _row({"contact": "unilateral"}, 7)])
    fig = scan_figure(words, 7.16)
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["coulomb", "unilateral"]
    two = _section({"k": [1.0, 2.0], "e": [5.0, 6.0, 7.0]},
                   [_row({"k": k, "e": e}, int(10 * k + e)) for k in (1.0, 2.0)
                    for e in (5.0, 6.0, 7.0)])
    fig = scan_figure(two, 7.16)
    maps = [ax for ax in fig.axes if ax.images]
    assert len(maps) == len(quantities(two)) == 4
    np.testing.assert_array_equal(maps[0].images[0].get_array(), [[0.15, 0.16, 0.17],
                                                                  [0.25, 0.26, 0.27]])
    three = _section({"a": [1], "b": [2], "c": [3]}, [_row({"a": 1, "b": 2, "c": 3}, 4)])
    assert "no figure for more than two keys" in scan_markdown(three)


def test_the_scan_dataset_marks_what_was_not_run():
    """A multirun that ran only some combinations: NaN where a job is missing."""
    section = _section({"k": [1.0, 2.0], "e": [5.0, 6.0]},
                       [_row({"k": 1.0, "e": 5.0}, 10), _row({"k": 2.0, "e": 6.0}, 20)])
    ds = api.scan_dataset(section)
    assert ds.Q_V.dtype == float
    assert float(ds.Q_V.sel(k=2.0, e=6.0)) == 20 and np.isnan(float(ds.Q_V.sel(k=1.0, e=6.0)))
    assert yaml.safe_load("7000") == 7000  # overrides are parsed as YAML (numbers stay numbers)
