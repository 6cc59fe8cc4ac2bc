"""fig:monokernel drawn from small synthetic panels: what the figure shows (the paper's Fig. 10:
state panels side by side, each with its action-space inset, red triangles at the limit cycle,
orange/blue noisy samples) and that it is legible at its printed width."""

from __future__ import annotations

import inspect

import matplotlib.text
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection, QuadMesh
from matplotlib.colors import to_hex
from matplotlib.lines import Line2D

from models.base import DEG, Axis
from pipeline.figures import style as figure_style
from pipeline.stages.operating_point import figure as kf
from pipeline.stages.operating_point.algorithm import FixedPointAction, OperatingPoint

WIDTH = figure_style.TEXT_INCHES
Y = Axis("y", "state", "m", 0.85, 1.75, 6, 1.0, "m")
XDOT = Axis("xdot", "state", "m/s", 0.0, 3.0, 7, 1.0, "m/s")
ALPHA = Axis("alpha", "action", "deg", 0.0, 45.0, 5, DEG, "rad")
LAMBDA = Axis("lambda", "action", "1", 1.0, 2.0, 4, 1.0, "1")


def panel(seed: int, title: str = "design", in_range: bool = True,
          found: bool = True) -> kf.KernelPanel:
    """A panel on a 6 x 7 state grid: a random viable fraction (zero in its first column and
    last row, so S_V is a proper subset); inset successors on the state grid's nodes (their
    intensity is the node's), some failing; 5 + 5 noisy samples and their successors."""
    rng = np.random.default_rng(seed)
    frac = rng.uniform(0.05, 0.4, (Y.n, XDOT.n))
    frac[:, 0] = 0.0
    frac[-1, :] = 0.0
    inset = [np.linspace(ALPHA.lo, ALPHA.hi, 9) * DEG, np.linspace(LAMBDA.lo, LAMBDA.hi, 8)]
    iy, ix = rng.integers(0, Y.n, (9, 8)), rng.integers(0, XDOT.n, (9, 8))
    inset_next = np.stack([Y.si_values()[iy], XDOT.si_values()[ix]], axis=-1)
    inset_outcome = (rng.uniform(size=(9, 8)) < 0.2).astype(np.int8)
    star = np.array([20.0 * DEG, 1.5])
    eta = np.array([5.0 * DEG, 0.1])
    inner = star + rng.uniform(-1, 1, (5, 2)) * eta
    ring = star + np.array([[1.5, 0.0], [-1.5, 0.5], [0.0, 1.8], [1.2, -1.2], [-1.9, 1.0]]) * eta
    samples = np.vstack([inner, ring]) if found else np.empty((0, 2))
    k = len(samples)
    sample_next = np.column_stack([rng.uniform(0.9, 1.2, k), rng.uniform(0.3, 1.6, k)])
    sample_outcome = np.zeros(k, np.int8)
    if k:
        sample_outcome[[2, 7]] = 1  # falls: no state reached
    action = star if found else np.full(2, np.nan)
    op = OperatingPoint(np.array([1.0, 1.0]), FixedPointAction(action, 0.0, action, in_range),
                        inset, inset_next, inset_outcome, samples,
                        np.repeat([False, True], k // 2), sample_next, sample_outcome)
    return kf.KernelPanel(title, (Y, XDOT), (ALPHA, LAMBDA), frac, frac > 0, op, eta)


def draw(panels: list[kf.KernelPanel], width: float = WIDTH):
    """The figure drawn (Agg) inside the paper's style, as the pipeline saves it."""
    with figure_style.figure_style():
        fig = kf.monokernel_figure(panels, width=width)
        FigureCanvasAgg(fig)
        fig.canvas.draw()
    return fig


def state_axes(fig):
    return [ax for ax in fig.axes if ax.get_label() == "state space"]


def inset_of(ax):
    (inset,) = [c for c in ax.child_axes if c.get_label() == "action space"]
    return inset


def scatter_offsets(ax, color: str) -> np.ndarray:
    pts = [c.get_offsets() for c in ax.collections if isinstance(c, PathCollection)
           and len(c.get_offsets()) and to_hex(c.get_facecolor()[0]) == color]
    return np.vstack(pts) if pts else np.empty((0, 2))


def triangles(ax) -> list[Line2D]:
    return [ln for ln in ax.get_lines() if ln.get_marker() == "^"
            and to_hex(ln.get_color()) == kf.LIMIT_CYCLE]


@pytest.fixture(scope="module")
def two():
    panels = [panel(1, "baseline"), panel(2, "optimum")]
    return panels, draw(panels)


def test_one_state_panel_per_design_each_with_one_inset(two):
    panels, fig = two
    axes = state_axes(fig)
    assert [ax.get_title().split("\n")[0] for ax in axes] == ["baseline", "optimum"]
    for ax in axes:
        assert len(ax.child_axes) == 1 and inset_of(ax) is ax.child_axes[0]
    # side by side: same row, baseline left
    (a, b) = (ax.get_position() for ax in axes)
    assert a.x1 <= b.x0 and np.isclose(a.y0, b.y0)
    # the inset lies inside its state panel
    for ax in axes:
        outer, inner = ax.get_window_extent(), inset_of(ax).get_window_extent()
        assert outer.x0 <= inner.x0 and inner.x1 <= outer.x1
        assert outer.y0 <= inner.y0 and inner.y1 <= outer.y1


def test_intensity_images_are_the_viable_fraction_and_that_of_the_state_reached(two):
    panels, fig = two
    for ax, p in zip(state_axes(fig), panels, strict=True):
        (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
        np.testing.assert_array_equal(np.ma.filled(mesh.get_array(), 0.0), p.viable_fraction)
        (inset_mesh,) = [c for c in inset_of(ax).collections if isinstance(c, QuadMesh)]
        # the successors lie on grid nodes: their intensity is the node's, 0 where they fall
        iy = np.rint((p.op.inset_next[..., 0] - Y.lo) / Y.spacing).astype(int)
        ix = np.rint((p.op.inset_next[..., 1] - XDOT.lo) / XDOT.spacing).astype(int)
        expect = np.where(p.op.inset_outcome == 0, p.viable_fraction[iy, ix], 0.0)
        np.testing.assert_allclose(np.ma.filled(inset_mesh.get_array(), 0.0), expect.T)
        # one colour scale for all panels and insets
        assert mesh.norm.vmax == inset_mesh.norm.vmax == max(q.viable_fraction.max()
                                                              for q in panels)


def test_red_triangles_at_the_operating_point_and_the_limit_cycle_action(two):
    panels, fig = two
    for ax, p in zip(state_axes(fig), panels, strict=True):
        (tri,) = triangles(ax)
        assert (tri.get_xdata()[0], tri.get_ydata()[0]) == (p.op.state[1], p.op.state[0])
        (tri,) = triangles(inset_of(ax))
        np.testing.assert_allclose([tri.get_xdata()[0], tri.get_ydata()[0]],
                                   [20.0, 1.5])  # deg, lambda
        assert to_hex(tri.get_markerfacecolor()) == kf.LIMIT_CYCLE


def test_orange_and_blue_samples_and_the_states_they_reach(two):
    panels, fig = two
    for ax, p in zip(state_axes(fig), panels, strict=True):
        op, ok = p.op, p.op.sample_outcome == 0
        scale = np.array([DEG, 1.0])
        for color, pick in ((kf.INNER, ~op.ring), (kf.RING, op.ring)):
            np.testing.assert_allclose(scatter_offsets(inset_of(ax), color),
                                       op.samples[pick] / scale)
            # successors as (xdot, y); a fall reaches no state
            np.testing.assert_allclose(scatter_offsets(ax, color),
                                       op.sample_next[pick & ok][:, ::-1])
    assert {to_hex(kf.INNER), to_hex(kf.RING)} == {"#e69f00", "#0072b2"}  # orange, blue


def test_legend_below_the_panels_names_every_mark(two):
    _, fig = two
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    for what in (r"within $\eta$", r"between $\eta$ and $2\eta$", "operating point",
                 r"$S_V$ outline"):
        assert sum(what in t for t in texts) == 1, (what, texts)
    box = legend.get_window_extent()
    for ax in state_axes(fig):  # it covers no data
        assert not box.overlaps(ax.get_window_extent())
        assert box.y1 <= ax.get_window_extent().y0


def test_typeset_axis_labels(two):
    _, fig = two
    for ax in state_axes(fig):
        assert ax.get_xlabel() == r"$\dot{x}$ [m/s]" and ax.get_ylabel() == r"$y$ [m]"
        inset = inset_of(ax)
        assert inset.get_xlabel() == r"$\alpha$ [deg]" and inset.get_ylabel() == r"$\lambda$"


def test_printed_width_and_type_no_smaller_than_7_pt(two):
    _, fig = two
    assert fig.get_size_inches()[0] == pytest.approx(WIDTH)
    texts = [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text()]
    assert len(texts) > 30  # titles, labels, tick labels, legend, colour bar
    small = [(t.get_text(), t.get_fontsize()) for t in texts
             if t.get_fontsize() < figure_style.MIN_FONT_PT]
    assert not small
    # and no size is set by the drawing itself: the style sets the printed sizes
    source = inspect.getsource(kf)
    assert "fontsize" not in source and "small" not in source


def test_one_design_alone_keeps_its_inset_and_a_legend_beside_it():
    fig = draw([panel(3, "monoped")])
    (ax,) = state_axes(fig)
    assert len(ax.child_axes) == 1
    assert fig.get_size_inches()[0] == pytest.approx(WIDTH)
    (legend,) = fig.legends
    assert not legend.get_window_extent().overlaps(ax.get_window_extent())
    assert legend.get_window_extent().x0 >= ax.get_window_extent().x1
    # the panel stays a readable size: neither squashed nor the page's height
    w, h = fig.get_size_inches()
    assert 2.0 < h < 5.0
    small = [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text()
             and t.get_fontsize() < figure_style.MIN_FONT_PT]
    assert not small


def legible(fig) -> None:
    """No text below 7 pt, and no two state panels (with their labels) overlapping."""
    small = [t.get_text() for t in fig.findobj(matplotlib.text.Text) if t.get_visible()
             and t.get_text() and t.get_fontsize() < figure_style.MIN_FONT_PT]
    assert not small
    boxes = [ax.get_tightbbox() for ax in state_axes(fig)]
    for i, a in enumerate(boxes):
        assert all(not a.overlaps(b) for b in boxes[i + 1:])
    for ax in state_axes(fig):
        assert ax.get_window_extent().width / fig.dpi >= 1.8  # inches: the inset stays legible


@pytest.mark.parametrize(("designs", "width", "rows"), [(2, WIDTH, 1), (3, WIDTH, 2),
                                                         (2, figure_style.COLUMN_INCHES, 2),
                                                         (1, figure_style.COLUMN_INCHES, 1)])
def test_more_designs_or_a_column_wrap_into_rows(designs, width, rows):
    fig = draw([panel(10 + k, f"design {k}") for k in range(designs)], width)
    axes = state_axes(fig)
    assert len(axes) == designs and all(len(ax.child_axes) == 1 for ax in axes)
    assert len({round(ax.get_position().y0, 6) for ax in axes}) == rows
    assert fig.get_size_inches()[0] == pytest.approx(width)
    legible(fig)
    (legend,) = fig.legends
    assert all(not legend.get_window_extent().overlaps(ax.get_window_extent()) for ax in axes)


def test_no_limit_cycle_in_range_or_none_found():
    fig = draw([panel(4, "closest", in_range=False), panel(5, "none", found=False)])
    closest, none = state_axes(fig)
    (tri,) = triangles(inset_of(closest))
    assert tri.get_markerfacecolor() == "none"  # hollow: not a limit cycle
    assert "no limit cycle in range" in closest.get_title()
    assert not triangles(inset_of(none)) and "no limit-cycle action found" in none.get_title()
    assert len(scatter_offsets(inset_of(none), kf.INNER)) == 0
    # the operating point itself is still marked, hollow: no limit cycle on it
    for ax in (closest, none):
        (tri,) = triangles(ax)
        assert tri.get_markerfacecolor() == "none"


def test_cell_outline_is_the_edge_of_the_drawn_cells():
    xs, ys = np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0])
    inside = np.array([[False, True, False], [False, False, False]])
    segs = kf.cell_outline(xs, ys, inside)
    assert len(segs) == 4  # one cell: its four sides, halfway to the neighbours
    assert segs[..., 0].min() == 0.5 and segs[..., 0].max() == 1.5
    assert segs[..., 1].min() == -1.0 and segs[..., 1].max() == 1.0
    two_cells = kf.cell_outline(xs, ys, np.array([[True, True, False], [False, False, False]]))
    assert len(two_cells) == 6  # the shared side is not drawn


def test_reached_intensity_is_read_conservatively():
    frac = np.array([[0.2, 0.4], [0.0, 0.3]])  # (y, xdot)
    ya = Axis("y", "state", "m", 0.0, 1.0, 2)
    xa = Axis("xdot", "state", "m/s", 0.0, 1.0, 2)
    nxt = np.array([[0.0, 1.0], [0.0, 0.5], [0.5, 0.5], [1.5, 0.0], [np.nan, np.nan]])
    got = kf.reached_intensity(nxt, np.array([0, 0, 0, 0, 1]), frac, (ya, xa))
    # on a node: its value; between nodes: the least corner; off the grid or a fall: 0
    np.testing.assert_allclose(got, [0.4, 0.2, 0.0, 0.0, 0.0])
