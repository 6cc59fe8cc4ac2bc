"""The grid limit (Richardson through three grids) on measures with known limits."""

from __future__ import annotations

import pytest

from pipeline.algorithms.extrapolation import grid_limit, three_grid_limit


@pytest.mark.parametrize(("limit", "C", "p"), [(0.3, 2.0, 1.0), (0.12, 0.5, 1.7),
                                               (1.0, -3.0, 0.6)])
def test_an_exact_power_law_gives_its_limit_and_order(limit, C, p):
    grids = (8, 12, 20)
    fit = three_grid_limit(grids, tuple(limit - C * n ** -p for n in grids))
    assert fit is not None
    assert fit.limit == pytest.approx(limit, rel=1e-9)
    assert fit.p == pytest.approx(p, rel=1e-8) and fit.C == pytest.approx(C, rel=1e-8)


def test_a_measure_that_does_not_converge_monotonically_has_no_limit():
    assert three_grid_limit((8, 12, 16), (0.1, 0.2, 0.15)) is None
    assert three_grid_limit((8, 12, 16), (0.1, 0.2, 0.35)) is None  # accelerating: no p > 0


def test_the_error_is_the_change_from_the_triple_below_and_predictions_check_each_grid():
    grids = [8, 12, 16, 20, 24]
    values = [0.3 - 2 * n ** -1.0 + 5 * n ** -2.0 for n in grids]  # a second-order term
    out = grid_limit(grids, values)
    assert out["from_grids"] == [16, 20, 24]
    assert abs(out["limit"] - 0.3) < out["error"] * 2 + 1e-12  # the estimate covers it
    assert out["error"] > 0
    assert set(out["predicted"]) == {20, 24}
    for row in out["predicted"].values():
        assert row["predicted"] == pytest.approx(row["measured"], rel=0.02)
    assert grid_limit([8, 12], [0.1, 0.2])["limit"] is None  # fewer than three grids


def test_the_resolution_table_shows_the_limit_its_error_and_the_check():
    from pipeline.report.experiments import resolution_markdown

    grids = [8, 12, 16, 20]
    hv = {"a": [0.3 - 2 * n ** -1.2 for n in grids], "b": [0.0, 0.0, 0.01, 0.02]}
    study = {"grids": grids, "hypervolume": hv,
             "limit": {k: grid_limit(grids, v) for k, v in hv.items()}}
    text = resolution_markdown(study, 4)
    row = next(ln for ln in text.splitlines() if ln.startswith("| limit |"))
    assert row == "| limit | 0.3000 | - |"  # b has no decelerating triple: no limit
    assert "| error estimate | 0.0000 | - |" in text
    assert "a 20: 0.2451 / 0.2451 (p = 1.20)" in text


def test_the_designs_table_shows_each_limit_beside_the_grids_value():
    from pipeline.report import text as rt
    from pipeline.report.comparison import kernel_markdown_table

    grids = [8, 12, 16, 20]
    limits = {"a": grid_limit(grids, [0.3 - 2 * n ** -1.2 for n in grids]),
              "b": grid_limit(grids, [0.0, 0.0, 0.01, 0.02])}
    rows = {lab: {"design": None, "hypervolume": 0.1, "published_hypervolume": None,
                  "S_V/S": 0.5} for lab in limits}
    reports = {lab: {"grid": {"x": 20, "y": 20, "u": 20, "v": 20}, "paper": {}, "hypervolume": 0.1}
               for lab in limits}
    text = kernel_markdown_table(rows, reports, rt.Reproduction(None), limits)
    assert "limit as the grid is refined (from 12^4, 16^4, 20^4)" in text
    assert "| a | - | 0.1000 | 0.3000 ± 0.0000 |" in text
    assert "| b | - | 0.1000 | - |" in text
