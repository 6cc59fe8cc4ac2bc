"""Model-comparison figures (fig:robustNoiseLevels, fig:setsize, fig:stepdown) on small
synthetic sets: panel layout, titles, and that the drawn data are the data given."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from pipeline.stages.comparison_figures import (
    cell_edges,
    noise_title,
    robust_noise_levels_figure,
    setsize_figure,
    speed_label,
    stepdown_figure,
    velocity_isoline,
)

N_S, N_A = 21, 31
S = np.linspace(0.0, 1.0, N_S)
ALPHA = np.linspace(-10.0, 70.0, N_A)


@pytest.fixture(autouse=True)
def close_figures():
    """Close every figure a test opened."""
    yield
    plt.close("all")


def band(lo: int, hi: int, a_lo: int, a_hi: int) -> np.ndarray:
    """A rectangle of True over state rows lo:hi and action columns a_lo:a_hi."""
    q = np.zeros((N_S, N_A), dtype=bool)
    q[lo:hi, a_lo:a_hi] = True
    return q


def noise_sets(etas: list[float]) -> tuple[dict, dict]:
    """Q_V per model and Q_R shrinking with eta (empty for SLIP at the largest level)."""
    q_v = {"slip": band(3, 18, 5, 25), "nslip": band(2, 20, 4, 28)}
    q_r = {"slip": [], "nslip": []}
    for i, eta in enumerate(etas):
        q_r["slip"].append((eta, band(3 + i, 18 - i, 5 + i, 25 - i) if i < len(etas) - 1
                            else np.zeros((N_S, N_A), dtype=bool)))
        q_r["nslip"].append((eta, band(2 + i, 20 - i, 4 + i, 28 - i)))
    return q_v, q_r


def test_noise_levels_figure_has_one_titled_panel_per_model_and_level():
    etas = [0.0, 2.5, 5.0]
    q_v, q_r = noise_sets(etas)
    fig = robust_noise_levels_figure(S, ALPHA, q_v, q_r, "one_step")
    assert isinstance(fig, Figure)
    axes = np.array(fig.axes).reshape(2, 3)
    assert [ax.get_title() for ax in axes[0]] == ["η = ±0°", "η = ±2.5°", "η = ±5°"]
    assert [ax.get_title() for ax in axes[1]] == [noise_title(e) for e in etas]
    assert "SLIP" in axes[0, 0].get_ylabel() and "NSLIP" in axes[1, 0].get_ylabel()
    assert "NSLIP" not in axes[0, 0].get_ylabel()
    assert axes[0, 1].get_ylabel() == "" and axes[0, 0].get_xlabel() == ""
    assert "[deg]" in axes[1, 2].get_xlabel()
    assert "one_step" in fig.get_suptitle()
    assert len(fig.legends) == 1
    texts = [t.get_text() for t in axes[0, 2].texts]
    assert any("emptyset" in t for t in texts)  # SLIP's empty Q_R is marked as empty


def test_noise_levels_panels_show_q_r_over_q_v_with_s_vertical():
    etas = [0.0, 2.5, 5.0]
    q_v, q_r = noise_sets(etas)
    fig = robust_noise_levels_figure(S, ALPHA, q_v, q_r, "invariant")
    ax = fig.axes[3 + 1]  # NSLIP, eta = 2.5
    shown = ax.images[0].get_array()
    assert shown.shape == (N_S, N_A)  # rows are s (vertical), columns alpha
    robust, viable = q_r["nslip"][1][1], q_v["nslip"]
    assert np.array_equal(np.ma.getmaskarray(shown), ~viable)
    assert np.array_equal(np.asarray(shown.filled(0)) == 1, robust)
    x0, x1, y0, y1 = ax.images[0].get_extent()
    assert (x0, x1) == pytest.approx((-10 - 4 / 3, 70 + 4 / 3))
    assert (y0, y1) == pytest.approx((-0.025, 1.025))


def test_noise_levels_figure_stays_a_grid_for_nine_levels():
    etas = [0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20]
    q_v, q_r = noise_sets(etas)
    fig = robust_noise_levels_figure(S, ALPHA, q_v, q_r, "one_step")
    assert len(fig.axes) == 18
    assert fig.get_figwidth() >= 2.0 * 9
    assert [ax.get_title() for ax in fig.axes[9:]] == [noise_title(e) for e in etas]


def test_noise_levels_figure_rejects_mismatched_shapes():
    q_v, q_r = noise_sets([0.0, 5.0])
    q_v["slip"] = q_v["slip"][:, :-1]
    with pytest.raises(ValueError, match="shape"):
        robust_noise_levels_figure(S, ALPHA, q_v, q_r, "one_step")


def report_rows() -> dict[str, list[dict]]:
    """Report rows per model, modes interleaved and levels out of order."""
    rows = {}
    for model, scale in (("slip", 0.5), ("nslip", 1.0)):
        rows[model] = []
        for eta in (5.0, 0.0, 10.0, 2.5):
            for mode, factor in (("invariant", 0.5), ("one_step", 1.0)):
                s_frac = scale * factor * (1 - eta / 20)
                rows[model].append({"mode": mode, "eta_deg": eta, "eta_grid_deg": eta - 0.1,
                                    "Q_R": int(1000 * s_frac), "S_R": int(100 * s_frac),
                                    "Q_R/Q": 0.2 * s_frac, "S_R/S": s_frac})
    return rows


def test_setsize_lines_carry_the_report_rows():
    rows = report_rows()
    fig = setsize_figure(rows)
    assert len(fig.axes) == 2
    ax_s, ax_q = fig.axes
    assert "S_R" in ax_s.get_ylabel() and "Q_R" in ax_q.get_ylabel()
    assert "[deg]" in ax_s.get_xlabel()
    for ax, key in ((ax_s, "S_R/S"), (ax_q, "Q_R/Q")):
        lines = {line.get_label(): line for line in ax.get_lines()}
        assert set(lines) == {"SLIP, one_step", "SLIP, invariant", "NSLIP, one_step",
                              "NSLIP, invariant"}
        for model in ("slip", "nslip"):
            for mode, style in (("one_step", "-"), ("invariant", "--")):
                line = lines[f"{model.upper()}, {mode}"]
                sel = sorted((r for r in rows[model] if r["mode"] == mode),
                             key=lambda r: r["eta_deg"])
                np.testing.assert_allclose(line.get_xdata(), [r["eta_deg"] for r in sel])
                np.testing.assert_allclose(line.get_ydata(), [r[key] for r in sel])
                assert line.get_linestyle() == style
                assert line.get_marker() == "o"
        colors = {lines["SLIP, one_step"].get_color(), lines["NSLIP, one_step"].get_color()}
        assert len(colors) == 2
        assert lines["SLIP, one_step"].get_color() == lines["SLIP, invariant"].get_color()
        assert ax.get_ylim()[0] == 0
    assert len(fig.legends) == 1


def test_cell_edges_are_halfway_between_unequal_levels():
    np.testing.assert_allclose(cell_edges(np.array([1000.0, 1500.0, 3000.0])),
                               [750.0, 1250.0, 2250.0, 3750.0])
    with pytest.raises(ValueError):
        cell_edges(np.array([1.0, 1.0]))


def sweep() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unequally spaced energies (given out of order) and S_V, S_R bands over s."""
    energies = np.array([1000.0, 1500.0, 1860.0, 3000.0, 7000.0])
    s_v = np.zeros((energies.size, N_S), dtype=bool)
    s_r = np.zeros_like(s_v)
    for i in range(energies.size):
        s_v[i, 2 + i:19 - i] = True
        s_r[i, 5 + i:16 - 2 * i] = True
    s_r[-1] = False  # S_R empty at the highest energy
    order = np.array([3, 0, 4, 2, 1])
    return energies[order], s_r[order], s_v[order]


def test_stepdown_isolines_follow_the_formula():
    energies, s_r, s_v = sweep()
    mass, speeds = 80.0, [3.2, 5.8, 10.8, 20.0]
    fig = stepdown_figure(energies, S, s_r, s_v, mass, speeds, 7.5)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    for v in (3.2, 5.8, 10.8):
        line = lines[speed_label(v)]
        x, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
        np.testing.assert_allclose(y, 1 - mass * v**2 / (2 * x))
        np.testing.assert_allclose(y, velocity_isoline(v, mass, x))
        assert np.all((y >= 0) & (y <= 1))
        assert line.get_linestyle() == "--" and line.get_color() == "black"
    # 10.8 m/s needs E >= m v^2 / 2 = 4665.6 J for s >= 0: the line starts there
    assert lines["10.8 m/s"].get_xdata()[0] == pytest.approx(80 * 10.8**2 / 2)
    assert "20 m/s" not in lines  # needs 16 kJ, beyond the sweep
    nominal = [line for line in ax.get_lines() if "nominal" in line.get_label()]
    assert len(nominal) == 1 and np.all(np.asarray(nominal[0].get_xdata()) == 1860.0)
    assert "[J]" in ax.get_xlabel() and "s" in ax.get_ylabel()
    assert "7.5" in ax.get_title()
    assert ax.get_xlim() == pytest.approx((750.0, 9000.0))


def test_stepdown_cells_show_s_r_over_s_v_sorted_by_energy():
    energies, s_r, s_v = sweep()
    fig = stepdown_figure(energies, S, s_r, s_v, 80.0, [3.2], 7.5, nominal_energy_J=None)
    ax = fig.axes[0]
    assert not [line for line in ax.get_lines() if "nominal" in line.get_label()]
    mesh = ax.collections[0]
    shown = mesh.get_array().reshape(N_S, energies.size)  # s vertical, energy horizontal
    order = np.argsort(energies)
    assert np.array_equal(np.ma.getmaskarray(shown), ~(s_v[order] | s_r[order]).T)
    assert np.array_equal(np.asarray(shown.filled(0)) == 1, s_r[order].T)
    np.testing.assert_allclose(mesh.get_coordinates()[0, :, 0],
                               cell_edges(np.sort(energies)))


def test_stepdown_rejects_wrong_shapes():
    energies, s_r, s_v = sweep()
    with pytest.raises(ValueError, match="n_E, n_s"):
        stepdown_figure(energies, S, s_r.T, s_v, 80.0, [3.2], 7.5)
