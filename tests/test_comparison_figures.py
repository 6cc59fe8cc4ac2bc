"""Model-comparison figures (fig:robustNoiseLevels, fig:setsize, fig:stepdown) on small
synthetic sets: panel layout, titles, and that the drawn data are the data given."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from pipeline.figures.comparison import (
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
    first_lines = [[ax.get_title().split("\n")[0] for ax in row] for row in axes]
    assert first_lines[0] == ["η = ±0°", "η = ±2.5°", "η = ±5°"]
    assert first_lines[1] == [noise_title(e) for e in etas]
    assert "SLIP" in axes[0, 0].get_ylabel() and "NSLIP" in axes[1, 0].get_ylabel()
    assert "NSLIP" not in axes[0, 0].get_ylabel()
    assert axes[0, 1].get_ylabel() == "" and axes[0, 0].get_xlabel() == ""
    assert "[deg]" in axes[1, 2].get_xlabel()
    assert "one_step" in fig.get_suptitle()
    assert len(fig.legends) == 1
    # each panel gives its share of Q_R once: in a free corner, else under its title
    for row, model in zip(axes, ("slip", "nslip"), strict=True):
        for ax, (_, q) in zip(row, q_r[model], strict=True):
            share = r"$Q_R = \emptyset$" if not q.any() else f"{100 * q.mean():.2g} %"
            said = [t.get_text() for t in ax.texts] + ax.get_title().split("\n")[1:]
            assert said == [share]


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
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert len(shown) == 18  # wrapped into rows of the text width, no empty panel shown
    assert fig.get_figwidth() == pytest.approx(7.16)
    assert [ax.get_title().split("\n")[0] for ax in shown[9:]] == [noise_title(e)
                                                                   for e in etas]


def test_noise_levels_of_a_model_ending_early_leave_no_empty_row():
    """SLIP's levels end (at its first empty one) before NSLIP's: its row is not padded to
    NSLIP's rows, and the panels above a missing one carry the alpha axis."""
    etas = [0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20]
    q_v, q_r = noise_sets(etas)
    q_r["slip"] = q_r["slip"][:6]
    fig = robust_noise_levels_figure(S, ALPHA, q_v, q_r, "one_step")
    grid = np.array(fig.axes).reshape(-1, 6)
    assert grid.shape == (3, 6)  # SLIP one row of six, NSLIP two
    assert all(ax.get_visible() for ax in grid[0])
    assert [ax.get_visible() for ax in grid[2]] == [True] * 3 + [False] * 3
    assert all(ax.get_xlabel() for ax in grid[1, 3:]) and not grid[0, 0].get_xlabel()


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
                rows[model].append({"mode": mode, "eta": eta, "unit": "deg",
                                    "eta_applied": eta - 0.1, "Q_R": int(1000 * s_frac),
                                    "S_R": int(100 * s_frac),
                                    "Q_R/Q": 0.2 * s_frac, "S_R/S": s_frac})
    return rows


def test_setsize_curve_from_the_margin_is_exact_at_every_level():
    """K(s) = [-1, 0, 2, 2, 5]: S_R at m nodes = {K >= m}: 4, 3, 3, 1, 1, 1, then empty at 6."""
    from pipeline.figures.comparison import setsize_curve

    x, y = setsize_curve(np.array([-1, 0, 2, 2, 5]), 2.5)
    np.testing.assert_allclose(x, 2.5 * np.arange(7))
    np.testing.assert_allclose(y, np.array([4, 3, 3, 1, 1, 1, 0]) / 5)
    x, y = setsize_curve(np.array([-1, -1]), 1.0)  # nothing viable: empty from level 0
    np.testing.assert_allclose(y, [0.0])


def test_setsize_draws_s_r_from_the_margin_and_q_r_where_it_is_known():
    """The S_R panel: the margin's exact step curve per model and mode, reaching 0 at the
    first empty level, with the threshold marked; the Q_R panel: each computed level over the
    noise interval it holds for; one colour per model, one line style per mode."""
    rows = report_rows()
    spacing = 2.5
    margins = {m: {mode: (np.array([-1, 0, 1, 2, 4 if mode == "one_step" else 2]), spacing)
                   for mode in ("one_step", "invariant")} for m in rows}
    fig = setsize_figure(rows, margins=margins)
    ax_s, ax_q = fig.axes
    assert "S_R" in ax_s.get_ylabel() and "Q_R" in ax_q.get_ylabel()
    assert "applied" in ax_q.get_xlabel() and "[deg]" in ax_q.get_xlabel()
    lines = {line.get_label(): line for line in ax_s.get_lines()
             if not line.get_label().startswith("_")}
    assert set(lines) == {"SLIP, one_step", "SLIP, invariant", "NSLIP, one_step",
                          "NSLIP, invariant"}
    for label, line in lines.items():
        mode = label.split(", ")[1]
        k = margins["slip"][mode][0]
        top = k.max()
        assert line.get_ydata()[-1] == 0 and line.get_ydata()[-2] == 0  # empty at top + 1
        np.testing.assert_allclose(line.get_xdata()[:top + 2], spacing * np.arange(top + 2))
        np.testing.assert_allclose(line.get_ydata()[:top + 2],
                                   [(k >= m).mean() for m in range(top + 2)])
        assert line.get_linestyle() == ("-" if mode == "one_step" else "--")
    marked = sorted({round(ln.get_xdata()[0], 6) for ln in ax_s.get_lines()
                     if ln.get_label().startswith("_") and len(ln.get_xdata()) == 2
                     and ln.get_xdata()[0] == ln.get_xdata()[1]})
    assert marked == [2 * spacing, 4 * spacing]  # the thresholds: max K of each mode
    assert lines["SLIP, one_step"].get_color() != lines["NSLIP, one_step"].get_color()
    # Q_R: a marker at every computed level's applied noise
    points = [ln for ln in ax_q.get_lines() if ln.get_marker() == "o"]
    got = sorted(round(x, 6) for ln in points for x in ln.get_xdata())
    want = sorted(round(r["eta_applied"], 6) for m in rows for r in rows[m])
    assert got == want
    assert ax_s.get_ylim()[0] == 0 and len(fig.legends) == 1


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


def test_noise_panels_are_titled_with_the_applied_noise():
    from pipeline.figures.comparison import noise_title

    assert noise_title(5.0) == "η = ±5°" and noise_title(5.0, 5.0) == "η = ±5°"
    assert noise_title(2.5, 2.4) == "η = ±2.40°\n(2.5° asked)"


def test_drawn_levels_end_at_the_first_empty_one():
    """Per model, only the levels with a non-empty S_R and its first empty one: no rows of
    empty panels (one_step SLIP drew 4 empty of 9 beside NSLIP, invariant 7 of 9)."""
    from types import SimpleNamespace

    from pipeline.engine.run_figures import drawn_levels

    def result(label, sizes):
        rows = [{"mode": "invariant", "eta": e, "half_width": 1, "S_R": n}
                for e, n in sizes.items()]
        return SimpleNamespace(label=label, robust=SimpleNamespace(rows=rows), spec=spec)

    etas = [0.0, 2.5, 5.0, 7.5, 10.0, 12.5]
    spec = SimpleNamespace(robust=SimpleNamespace(eta=etas),
                           context=SimpleNamespace(figures=SimpleNamespace(noise_levels=[])))
    a = result("slip", dict(zip(etas, [30, 20, 0, 0, 0, 0], strict=True)))
    b = result("nslip", dict(zip(etas, [30, 25, 10, 0, 0, 0], strict=True)))
    assert drawn_levels([a, b], "invariant") == {"slip": [0.0, 2.5, 5.0],
                                                 "nslip": [0.0, 2.5, 5.0, 7.5]}
    spec.context.figures.noise_levels = [12.5, 0.0]
    assert drawn_levels([a, b], "invariant") == {"slip": [0.0, 12.5], "nslip": [0.0, 12.5]}


def test_rummel_map_hatches_the_other_models_q_v_and_writes_the_ratio():
    """fig:rummelT draws SLIP's Q_V hatched (inside and outside unambiguous, as in the
    paper), with a legend entry that gives the Q_V ratio."""
    from matplotlib.contour import ContourSet

    from models.base import Axis
    from pipeline.algorithms.grid import Grid
    from pipeline.stages.transition.figure import transition_map_figure

    grid = Grid((Axis("s", "state", "1", 0.0, 1.0, 6), Axis("alpha", "action", "deg", 0, 50, 5)))
    outcome = np.zeros(grid.shape, np.int8)
    nxt = np.full((*grid.shape, 1), 0.5)
    mask = np.zeros(grid.shape, bool)
    mask[2:4, 1:3] = True
    fig = transition_map_figure(grid, outcome, nxt, "NSLIP", outline=(mask, "SLIP Q_V",
                                                                     "|Q_V| NSLIP / SLIP = 1.36"))
    ax = fig.axes[0]
    hatched = [c for c in ax.collections if isinstance(c, ContourSet) and c.filled]
    assert len(hatched) == 1 and list(hatched[0].hatches) == ["//"]  # sparse: colours show
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert "SLIP Q_V (|Q_V| NSLIP / SLIP = 1.36)" in legend
    assert not ax.texts  # the ratio is in the legend, not over the map
    plt.close(fig)


def test_pso_figure_is_colour_safe_typeset_and_keeps_legends_off_the_data():
    """fig:pso: no red/green pair (Okabe-Ito colours), typeset parameter symbols, every
    legend below its axes (it covered the curves), no hard-coded 7 pt legends."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_hex

    from pipeline.figures.pso import PALETTE, pso_figure, symbol

    assert symbol("k_v") == "$k_{v}$" and symbol("k11") == "$k_{11}$"
    assert symbol("kij") == "$k_{ij}$"
    history = [{"iteration": i, "best": 0.1 * i, "mean": 0.05 * i, "variance": 10.0 ** -i}
               for i in range(1, 5)]
    box = {"k_v": [0, 1], "k11": [0, 1], "k22": [0, 1], "kij": [-1, 1]}
    fig = pso_figure(history, [[0.5, 0.5, 0.5, 0.0]] * 4, box,
                     {"baseline": 0.05, "paper optimum": 0.2}, 1e-5, "PSO")
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    used = {to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()}
    assert used <= {to_hex(c) for c in PALETTE} | {"#000000"}
    assert not {"#d62728", "#2ca02c"} & used  # tab:red, tab:green
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend.get_window_extent(renderer).y1 <= ax.get_window_extent(renderer).y0
        assert all(t.get_fontsize() >= 7 for t in legend.get_texts())
    labels = {t.get_text() for t in fig.axes[2].get_legend().get_texts()}
    assert any(label.startswith("$k_{11}$ = ") for label in labels)
