"""Bifurcation diagram (paper §II-B, Fig. 2): fixed points, slopes and basins on toy maps with known
answers, and properties on the real SLIP map checked against the model itself."""

import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.figure import Figure

from pipeline.stages.bifurcation.algorithm import FixedPoints, fixed_points
from pipeline.stages.bifurcation.basins import basins
from pipeline.stages.bifurcation.branches import stable_alpha_range
from pipeline.stages.bifurcation.figure import bifurcation_figure

S = np.linspace(0.0, 1.0, 101)  # spacing 0.01
A = np.linspace(0.0, 1.0, 11)  # the toy's "angles" a = j / 10 [rad]
WIDE_FAIL, NARROW_FAIL, JUMP = 6, 5, 4  # toy columns with a defect


def roots(a):
    """The cubic toy's fixed points r1 < r2 < r3 at action a (r1 on a grid node)."""
    return 0.2 + 0.1 * a, 0.5 + 0.0123 * a, 0.8 - 0.0537 * a


def gain(a):
    return 5.0 + 25.0 * a**2


def cubic_step(points):
    """P(s, a) = s - c(a) (s - r1)(s - r2)(s - r3), with defects in three columns."""
    s, a = points[:, 0], points[:, 1]
    r1, r2, r3 = roots(a)
    nxt = s - gain(a) * (s - r1) * (s - r2) * (s - r3)
    col = np.rint(a * 10).astype(int)
    fail = (col == WIDE_FAIL) & (s >= 0.65) & (s <= 0.85)  # covers grid nodes around r3
    fail |= (col == NARROW_FAIL) & (np.abs(s - r3) < 0.001)  # between two ok nodes
    jump = (col == JUMP) & (s >= 0.6) & (s < 0.65)  # P - s changes sign twice, no root
    nxt = np.where(jump, s - 0.05, nxt)
    out = np.where(fail, 2, 0).astype(np.int8)
    return np.where(fail, np.nan, nxt)[:, None], out


def cached(step, s=S, a=A):
    pts = np.stack([m.ravel() for m in np.meshgrid(s, a, indexing="ij")], axis=1)
    nxt, out = step(pts)
    return out.reshape(len(s), len(a)), nxt.reshape(len(s), len(a), 1)


def analytic(a):
    """Fixed points and slopes 1 - c prod_{k != i} (r_i - r_k) of the cubic toy."""
    r = np.array(roots(a))
    c = gain(a)
    slope = [1 - c * np.prod([r[i] - r[k] for k in range(3) if k != i]) for i in range(3)]
    return r, np.array(slope)


@pytest.fixture(scope="module")
def cubic():
    outcome, nxt = cached(cubic_step)
    return outcome, nxt, fixed_points(cubic_step, S, A, outcome, nxt)


def test_fixed_points_and_slopes_match_the_analytic_toy(cubic):
    _, _, fp = cubic
    assert isinstance(fp, FixedPoints)
    assert np.all(np.diff(fp.column) >= 0)
    for j, a in enumerate(A):
        r, slope = analytic(a)
        here = fp.column == j
        # r3 lies where the model fails: no fixed point there; in column JUMP the jumps at 0.6
        # and 0.65 are sign changes of P - s between ok nodes, but not roots
        keep = [0, 1] if j in (WIDE_FAIL, NARROW_FAIL) else [0, 1, 2]
        assert here.sum() == len(keep), j
        np.testing.assert_allclose(fp.s[here], r[keep], rtol=0, atol=1e-9)
        np.testing.assert_allclose(fp.slope[here], slope[keep], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(fp.stable[here], np.abs(slope[keep]) < 1)
        np.testing.assert_array_equal(fp.alpha[here], a)
    assert fp.residual.max() < 1e-12


def test_flip_and_saddle_stability(cubic):
    _, _, fp = cubic
    # a = 0: r1, r3 stable (slope 0.1), r2 unstable (1.45); a = 1: all three unstable
    np.testing.assert_array_equal(fp.stable[fp.column == 0], [True, False, True])
    np.testing.assert_array_equal(fp.stable[fp.column == 10], [False, False, False])
    assert np.all(fp.slope[fp.column == 10][[0, 2]] < -1)  # lost stability by a flip


def test_roots_on_grid_nodes_are_found_once():
    # P(s) = s + 0.8 (s - r)(s - 0.5): column 0 has both roots on grid nodes (d = 0 there
    # exactly); in column 1 the lower root is 2e-13 off its node, so |d| <= tol at the node and
    # d changes sign next to it: still one fixed point, not a node root plus a bracket root
    s5 = S[50]
    r = np.array([S[30], S[30] + 2e-13])

    def step(points):
        s, j = points[:, 0], np.rint(points[:, 1] * 10).astype(int)
        return (s + 0.8 * (s - r[j]) * (s - s5))[:, None], np.zeros(len(s), np.int8)

    outcome, nxt = cached(step, a=A[:2])
    assert np.sign(nxt[29:32, 1, 0] - S[29:32]).tolist() == [1, 1, -1]
    fp = fixed_points(step, S, A[:2], outcome, nxt)
    assert fp.column.tolist() == [0, 0, 1, 1]
    assert fp.s.tolist() == [S[30], s5, S[30], s5]
    np.testing.assert_allclose(fp.slope, [1 - 0.16, 1 + 0.16] * 2, atol=1e-9)


def test_no_fixed_points():
    def step(points):
        return (points[:, :1] * 0.5 + 0.6), np.zeros(len(points), np.int8)  # P(s) > s on [0, 1]

    outcome, nxt = cached(step, a=A[:3])
    fp = fixed_points(step, S, A[:3], outcome, nxt)
    assert len(fp) == 0 and fp.s.shape == (0,)
    assert stable_alpha_range(fp) is None
    assert (basins(S, outcome, nxt, fp) == -1).all()


def exact_basin(step, s0, a, fp_s, n=400):
    """Index (into fp_s) the exact toy map's orbit of s0 converges to, its closest approach
    to the unstable root r2 (the basin boundary), or (-1, .) if it fails."""
    s, closest = s0, np.inf
    r2 = roots(a)[1]
    for _ in range(n):
        closest = min(closest, abs(s - r2))
        nxt, out = step(np.array([[s, a]]))
        if out[0] != 0 or not 0 <= nxt[0, 0] <= 1:
            return -1, closest
        s = nxt[0, 0]
    k = int(np.argmin(np.abs(fp_s - s)))
    return (k if abs(fp_s[k] - s) < 1e-9 else -1), closest


def test_basins_of_the_cubic_toy(cubic):
    outcome, nxt, fp = cubic
    basin = basins(S, outcome, nxt, fp)
    assert basin.shape == outcome.shape and basin.dtype.kind == "i"
    # column 0: r1 = 0.2, r3 = 0.8 stable, r2 = 0.5 unstable (a grid node): [0, r2) -> r1,
    # (r2, 1] -> r3 (P(0) = 0.4 < r2 < 0.6 = P(1)); the node on r2 stays on it forever
    idx = np.flatnonzero(fp.column == 0)
    below, above = S < 0.5 - 0.02, S > 0.5 + 0.02
    assert (basin[below, 0] == idx[0]).all()
    assert (basin[above, 0] == idx[2]).all()
    assert basin[50, 0] == -1
    # columns 1-3 (stable r1, r3): agree with the exact map's orbit away from the boundary
    checked = 0
    for j in (1, 2, 3):
        here = np.flatnonzero(fp.column == j)
        for i in range(len(S)):
            k, closest = exact_basin(cubic_step, S[i], A[j], fp.s[here])
            if closest > 0.03:
                assert basin[i, j] == (here[k] if k >= 0 else -1), (i, j)
                checked += 1
    assert checked > 250
    # column 10 has no stable fixed point; every index points at a stable one of its column
    assert (basin[:, 10] == -1).all()
    inside = basin >= 0
    assert fp.stable[basin[inside]].all()
    assert (fp.column[basin[inside]] == np.nonzero(inside)[1]).all()


def test_basins_fail_through_cells_with_a_failing_corner():
    # one column: s < 0.095 fails; P contracts to 0.5 on [0.095, 0.805]; (0.805, 0.905] jumps
    # to 0.0975, inside the cell [0.09, 0.10] whose lower corner fails; (0.905, 1] jumps onto
    # the node 0.10 (1e-14 below it: "on the node" within 1e-12), which needs that node only
    def step(points):
        s = points[:, 0]
        nxt = np.where(s <= 0.805, 0.5 + 0.5 * (s - 0.5),
                       np.where(s <= 0.905, 0.0975, S[10] - 1e-14))
        fail = s < 0.095
        return np.where(fail, np.nan, nxt)[:, None], np.where(fail, 2, 0).astype(np.int8)

    outcome, nxt = cached(step, a=A[:1])
    fp = fixed_points(step, S, A[:1], outcome, nxt)
    assert fp.s.tolist() == [0.5] and fp.stable.tolist() == [True]
    np.testing.assert_allclose(fp.slope, [0.5], atol=1e-9)
    basin = basins(S, outcome, nxt, fp)[:, 0]
    expected = np.full(len(S), -1)
    expected[10:81] = 0
    expected[91:] = 0
    np.testing.assert_array_equal(basin, expected)
    assert stable_alpha_range(fp) == (0.0, 0.0)


def test_stable_alpha_range_in_degrees(cubic):
    _, _, fp = cubic
    lo, hi = stable_alpha_range(fp)
    a_stable = [a for a in A if (np.abs(analytic(a)[1]) < 1).any()]
    assert lo == pytest.approx(np.rad2deg(min(a_stable)), abs=1e-12)
    assert hi == pytest.approx(np.rad2deg(max(a_stable)), abs=1e-12)
    assert hi < np.rad2deg(1.0)  # the a = 1 column has none


def test_figure_draws_solid_and_dashed_branches(cubic):
    outcome, nxt, fp = cubic
    fig = bifurcation_figure(S, A, outcome, fp, basins(S, outcome, nxt, fp), title="toy")
    assert isinstance(fig, Figure)
    red = [ln for ln in fig.axes[0].get_lines() if ln.get_color() == "red"]
    assert {ln.get_linestyle() for ln in red} >= {"-", "--"}
    # the stable r1 branch is drawn as one solid line through its columns (sorted by alpha)
    solid = [ln for ln in red if ln.get_linestyle() == "-"]
    longest = max(solid, key=lambda ln: len(ln.get_xdata()))
    assert np.all(np.diff(longest.get_xdata()) > 0)
    assert len(longest.get_xdata()) >= 5
    plt.close(fig)


# --- the real SLIP map -------------------------------------------------------------------


@pytest.fixture(scope="module")
def slip_map():
    from models import slip
    from pipeline.algorithms.grid import Grid

    n = 120
    axes = tuple(dataclasses.replace(a, n=n) for a in slip.AXES)
    params = slip.Params()
    nxt, out = slip.step(params, Grid(axes).points((slice(None), slice(None))))
    outcome, nxt = out.reshape(n, n), nxt.reshape(n, n, 1)
    s, alpha = axes[0].si_values(), axes[1].si_values()

    def step(points):
        return slip.step(params, points)

    fp = fixed_points(step, s, alpha, outcome, nxt)
    return step, axes, s, alpha, outcome, nxt, fp


def test_slip_fixed_points_are_roots_of_the_model(slip_map):
    step, _, _, _, _, _, fp = slip_map
    assert len(fp) > 10 and fp.stable.any() and not fp.stable.all()
    nxt, out = step(np.stack([fp.s, fp.alpha], axis=1))
    assert (out == 0).all()
    assert np.abs(nxt[:, 0] - fp.s).max() < 1e-9


def test_slip_slopes(slip_map):
    step, _, s, _, outcome, nxt, fp = slip_map
    assert (np.abs(fp.slope[fp.stable]) < 1).all() and (np.abs(fp.slope[~fp.stable]) >= 1).all()
    # against a plain central difference on the model (another step size, another scheme),
    # where the model does not fail within 1e-4 of s*; closer to a failure boundary (the
    # roots found inside cells with a failing corner, some 1e-7 from it) P curves too much
    # for either at 1e-5 accuracy: loosely, against a smaller step
    def central(h):
        up, o1 = step(np.stack([fp.s + h, fp.alpha], axis=1))
        dn, o2 = step(np.stack([fp.s - h, fp.alpha], axis=1))
        return np.where((o1 == 0) & (o2 == 0), (up - dn)[:, 0] / (2 * h), np.nan)

    far = np.isfinite(central(1e-4))
    assert far.sum() > 0.8 * len(fp)
    np.testing.assert_allclose(fp.slope[far], central(1e-7)[far], atol=1e-5)
    close = ~far & np.isfinite(central(1e-8))
    np.testing.assert_allclose(fp.slope[close], central(1e-8)[close], rtol=1e-4)
    # and, loosely, against the cached map: a parabola through the three nearest nodes
    checked = 0
    for k in range(len(fp)):
        i = int(np.clip(np.rint((fp.s[k] - s[0]) / (s[1] - s[0])), 1, len(s) - 2))
        j = fp.column[k]
        if (outcome[i - 1:i + 2, j] == 0).all():
            poly = np.polyfit(s[i - 1:i + 2], nxt[i - 1:i + 2, j, 0], 2)
            fd = np.polyval(np.polyder(poly), fp.s[k])
            assert abs(fp.slope[k] - fd) <= 0.2 + 0.1 * abs(fd), k
            checked += fp.stable[k]
    assert checked >= 2


def test_slip_orbits_converge_to_stable_fixed_points(slip_map):
    step, _, _, _, _, _, fp = slip_map
    k = np.flatnonzero(fp.stable & (np.abs(fp.slope) < 0.5))
    assert len(k)
    x = fp.s[k] + 1e-3
    for _ in range(50):
        nxt, out = step(np.stack([x, fp.alpha[k]], axis=1))
        assert (out == 0).all()
        x = nxt[:, 0]
    assert np.abs(x - fp.s[k]).max() < 1e-8


def test_slip_basins_converge_under_the_model(slip_map):
    step, axes, s, alpha, outcome, nxt, fp = slip_map
    basin = basins(s, outcome, nxt, fp)
    i, j = np.nonzero(basin >= 0)
    assert len(i) > 20
    assert fp.stable[basin[i, j]].all() and (fp.column[basin[i, j]] == j).all()
    x = s[i]
    for _ in range(300):
        nx, out = step(np.stack([x, alpha[j]], axis=1))
        assert (out == 0).all()
        x = nx[:, 0]
    assert np.abs(x - fp.s[basin[i, j]]).max() < 1e-6
    # states above the unstable fixed point of a column are not in the basin
    for c in np.unique(fp.column[fp.stable]):
        unstable = fp.s[(fp.column == c) & ~fp.stable & (fp.slope > 1)]
        stable_s = fp.s[(fp.column == c) & fp.stable]
        above = unstable[unstable > stable_s.max()]
        if len(above):
            assert (basin[s > above.min() + 2 * (s[1] - s[0]), c] == -1).all()
    rng = stable_alpha_range(fp)
    assert rng is not None
    lo, hi = rng
    assert axes[1].lo <= lo <= hi <= axes[1].hi


def test_basins_of_every_kth_state_are_the_full_grids_there(slip_map):
    """A figure's grid: orbits started only from every k-th state of every k-th column get
    the basins those states have on the whole grid (each orbit runs on the whole map), with
    the model stepped in cells with a failing corner; the others are -1."""
    step, _, s, alpha, outcome, nxt, fp = slip_map
    full = basins(s, outcome, nxt, fp, step=step, alpha_values=alpha)
    for every in ((1, 1), (2, 3), (4, 4), (7, 5)):
        part = basins(s, outcome, nxt, fp, step=step, alpha_values=alpha, every=every)
        assert np.array_equal(part[::every[0], ::every[1]], full[::every[0], ::every[1]])
        drawn = np.zeros(full.shape, bool)
        drawn[::every[0], ::every[1]] = True
        assert (part[~drawn] == -1).all()
    assert (full >= 0).sum() > 20
    # a block of columns (first_column) decimated the same way
    cols = slice(12, 60)
    part = basins(s, outcome[:, cols], nxt[:, cols], fp, step=step, alpha_values=alpha[cols],
                  first_column=cols.start, every=(3, 4))
    assert np.array_equal(part[::3, ::4], full[::3, cols][:, ::4])


@settings(max_examples=200, deadline=None)
@given(n_s=st.integers(2, 20000), n_a=st.integers(2, 20000), points=st.integers(1, 10**8),
       stride=st.integers(1, 40), chunk=st.one_of(st.none(), st.integers(1, 4096)))
def test_column_blocks_tile_the_columns_in_whole_strides(n_s, n_a, points, stride, chunk):
    """Blocks of columns: consecutive, covering every column, each (but the last) a whole
    number of figure strides, of whole chunks where the chunk is a multiple of the stride,
    and never much wider than the budget asks (or one chunk)."""
    from models import slip
    from pipeline.algorithms.grid import Grid
    from pipeline.stages.bifurcation.store import BIFURCATION_SPLIT, column_blocks

    grid = Grid((dataclasses.replace(slip.AXES[0], n=n_s), dataclasses.replace(slip.AXES[1],
                                                                                n=n_a)))
    blocks = column_blocks(grid, points, stride, chunk)
    assert blocks[0].start == 0 and blocks[-1].stop == n_a
    assert all(a.stop == b.start for a, b in zip(blocks[:-1], blocks[1:], strict=True))
    widths = {b.stop - b.start for b in blocks[:-1]}
    assert len(widths) <= 1
    width = blocks[0].stop - blocks[0].start if len(blocks) > 1 else None
    if width is not None:
        assert width % stride == 0
        aligned = chunk is not None and chunk < n_a and chunk % stride == 0
        if aligned:
            assert width % chunk == 0
        target = max(1, points // BIFURCATION_SPLIT // n_s)
        assert width <= max(1.5 * target, chunk if aligned else stride) + (
            chunk if aligned else stride)
