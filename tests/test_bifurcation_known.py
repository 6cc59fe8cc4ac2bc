"""Bifurcation diagram (paper §II-B, Fig. 2) against known answers on coarse grids: a quadratic
apex map with a fold in closed form, and the real SLIP map against its own orbits.

The toy P(s, a) = s + b - (s - C)^2 / W, b = sign (a - a_f), has the fixed points
s_pm = C +- sqrt(b W) for b > 0, with P'(s_pm) = 1 -+ 2 sqrt(b / W): s_+ is stable (for
b < W), s_- unstable, and the two meet at the fold a = a_f, s = C (there P = s and P' = 1);
sign = 1 has its fixed points above a_f, sign = -1 below. It fails above
s = tau = C + W / 4 + b + EPS, just above the map's maximum C + W / 4 + b, so no orbit of a
state in (s_-, tau] ever reaches the failing states: that interval maps into itself, and (a
quadratic map before its first period doubling) all of it converges to s_+. The basin of s_+
is (s_-, tau] exactly.
"""

import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pytest

from models.base import FALL, OK
from pipeline.stages.bifurcation.algorithm import fixed_points
from pipeline.stages.bifurcation.basins import basins
from pipeline.stages.bifurcation.branches import limit_cycle_branches
from pipeline.stages.bifurcation.figure import draw_branches

C, W, EPS = 60.5 / 199, 0.4, 1e-3  # C: the middle of a cell of the 200-row grid


def toy(sign, a_fold):
    def step(points):
        s, a = points[:, 0], sign * (points[:, 1] - a_fold)
        fail = s > C + W / 4 + a + EPS
        nxt = s + a - (s - C) ** 2 / W
        return np.where(fail, np.nan, nxt)[:, None], np.where(fail, FALL, OK).astype(np.int8)
    return step


def cached(step, s, a):
    pts = np.stack([m.ravel() for m in np.meshgrid(s, a, indexing="ij")], axis=1)
    nxt, out = step(pts)
    return out.reshape(len(s), len(a)), nxt.reshape(len(s), len(a), 1)


def grid_200(sign):
    """200 x 200 and a_f: one column at b = 2e-6, where s_- and s_+ lie in one grid cell."""
    a = 0.23 / 199 * (np.arange(200) - 30)
    return np.linspace(0.0, 1.0, 200), a, (-2e-6 if sign > 0 else a[170] + 2e-6)


def grid_180(sign):
    """180 x 161 (non-square) and a_f, between two columns."""
    a = np.linspace(-0.03, 0.2, 161)
    return np.linspace(0.0, 1.0, 180), a, (0.0 if sign > 0 else 0.17)


GRIDS = {"200x200": grid_200, "180x161": grid_180}


@pytest.fixture(scope="module", params=[(g, sign) for g in GRIDS for sign in (1, -1)],
                ids=lambda p: f"{p[0]}-{'a' if p[1] > 0 else 'minus_a'}")
def toy_map(request):
    name, sign = request.param
    s, a, a_fold = GRIDS[name](sign)
    step = toy(sign, a_fold)
    outcome, nxt = cached(step, s, a)
    b = sign * (a - a_fold)
    return b, a_fold, step, s, a, outcome, nxt, fixed_points(step, s, a, outcome, nxt)


def test_fixed_points_in_closed_form(toy_map):
    b, _, _, s, a, outcome, nxt, fp = toy_map
    d = np.where(outcome == OK, nxt[..., 0] - s[:, None], np.nan)
    with np.errstate(invalid="ignore"):
        seen = (d[:-1] * d[1:] < 0).any(axis=0)  # a sign change on the grid in the column
    # the cases the grid alone misses: both roots in one cell (the 200-column grid's column
    # at b = 2e-6), and s_+ in a cell whose upper corner fails (s_+ comes within EPS of tau)
    assert ((b > 0) & ~seen).sum() == (1 if len(a) == 200 else 0)
    cell = np.floor((C + np.sqrt(np.maximum(b, 0) * W)) / (s[1] - s[0])).astype(int)
    assert ((b > 0) & (outcome[cell + 1, np.arange(len(a))] != OK)).sum() >= 3
    for j in range(len(a)):
        here = fp.column == j
        if b[j] <= 0:
            assert not here.any()
            continue
        root = np.sqrt(b[j] * W)
        # every column with b > 0 has both, exact
        np.testing.assert_allclose(fp.s[here], [C - root, C + root], rtol=0, atol=1e-9)
        np.testing.assert_allclose(fp.slope[here], [1 + 2 * root / W, 1 - 2 * root / W],
                                   rtol=0, atol=1e-6)
        assert fp.stable[here].tolist() == [False, True]


def test_the_fold_is_located_on_the_model(toy_map):
    b, a_fold, _, s, a, _, _, fp = toy_map
    assert len(fp.fold_alpha) == 1
    assert abs(fp.fold_alpha[0] - a_fold) < 1e-9 and abs(fp.fold_s[0] - C) < 1e-6
    lower, upper = fp.fold_ends[0]
    nearest = np.flatnonzero(b > 0)[np.argmin(np.abs(a[b > 0] - a_fold))]
    assert fp.column[lower] == fp.column[upper] == nearest  # the grid's last column before it
    arc = fp.fold_arc[0]  # fixed points of the model all along: b = (s - C)^2 / W
    sign = np.sign(b[-1] - b[0])
    np.testing.assert_allclose(sign * (arc[:, 0] - a_fold), (arc[:, 1] - C) ** 2 / W, rtol=0,
                               atol=1e-12)
    np.testing.assert_array_equal(arc[[0, -1], 1], fp.s[[lower, upper]])
    assert arc[len(arc) // 2].tolist() == [fp.fold_alpha[0], fp.fold_s[0]]


def red_lines(fp, s, n_alpha):
    """(style, x [deg], y) of every red line draw_branches draws for fp."""
    fig, ax = plt.subplots()
    label, folds = limit_cycle_branches(fp, s, n_alpha)
    draw_branches(ax, fp, label, folds)
    lines = [(ln.get_linestyle(), np.asarray(ln.get_xdata(), float),
              np.asarray(ln.get_ydata(), float))
             for ln in ax.get_lines() if ln.get_color() == "red"]
    plt.close(fig)
    return lines


def ends_near(lines, style, point, tol):
    return [ln for ln in lines if ln[0] == style and any(
        abs(ln[1][k] - point[0]) <= tol[0] and abs(ln[2][k] - point[1]) <= tol[1]
        for k in (0, -1))]


def test_drawn_branches_meet_at_the_fold(toy_map):
    _, a_fold, _, s, a, _, _, fp = toy_map
    lines = red_lines(fp, s, len(a))
    fold = (np.rad2deg(a_fold), C)  # drawn over degrees
    tol = (1e-7, 1e-6)
    assert ends_near(lines, "-", fold, tol), "the stable branch does not reach the fold"
    assert ends_near(lines, "--", fold, tol), "the unstable branch does not reach the fold"


def test_basin_is_the_closed_form_interval(toy_map):
    b, _, step, s, a, outcome, nxt, fp = toy_map
    h = s[1] - s[0]
    basin = basins(s, outcome, nxt, fp, step=step, alpha_values=a)
    da = abs(a[1] - a[0])
    checked = 0
    for j in range(len(a)):
        here = np.flatnonzero((fp.column == j) & fp.stable)
        assert len(here) == (b[j] > 0), j
        if b[j] <= 0:
            assert (basin[:, j] == -1).all()
            continue
        if b[j] <= 1.5 * da:  # the fold's column: a boundary layer
            continue
        lo, hi = C - np.sqrt(b[j] * W), C + W / 4 + b[j] + EPS  # the basin (lo, hi]
        interior = (s > lo + 2 * h) & (s < hi - 2 * h)
        outside = (s < lo - 2 * h) | (s > hi + 2 * h)
        assert (basin[interior, j] == here[0]).all(), (j, np.flatnonzero(
            interior & (basin[:, j] != here[0])))
        assert (basin[outside, j] == -1).all(), j
        checked += interior.sum()
    assert checked > 0.25 * len(s) * len(a)


# --- the real SLIP map -------------------------------------------------------------------


def slip_grid(n_s, n_alpha):
    from models import slip
    from pipeline.algorithms.grid import Grid

    axes = (dataclasses.replace(slip.AXES[0], n=n_s), dataclasses.replace(slip.AXES[1], n=n_alpha))
    params = slip.Params()
    nxt, out = slip.step(params, Grid(axes).points((slice(None), slice(None))))

    def step(points):
        return slip.step(params, points)

    s, alpha = axes[0].si_values(), axes[1].si_values()
    outcome, nxt = out.reshape(n_s, n_alpha), nxt.reshape(n_s, n_alpha, 1)
    return step, s, alpha, outcome, nxt, fixed_points(step, s, alpha, outcome, nxt)


@pytest.fixture(scope="module", params=[(200, 200), (180, 161)], ids=["200x200", "180x161"])
def slip_map(request):
    return slip_grid(*request.param)


def model_converges(step, s, alpha, s_star, n=3000, tol=1e-7):
    """Whether the model's own orbit of each s (at alpha) converges to s_star (arrays)."""
    x, a, target = s.astype(float), alpha.astype(float), s_star.astype(float)
    result = np.zeros(len(x), bool)
    idx = np.arange(len(x))
    for _ in range(n):
        done = np.abs(x - target) < tol
        result[idx[done]] = True
        idx, x, a, target = idx[~done], x[~done], a[~done], target[~done]
        if not len(idx):
            break
        nxt, out = step(np.stack([x, a], axis=1))
        ok = out == OK
        idx, x, a, target = idx[ok], nxt[ok, 0], a[ok], target[ok]
    return result


def test_slip_basin_holes_are_the_models_own(slip_map):
    """No hole inside the basin's outline in a column, except states that the model itself does
    not take to the fixed point (near the flip at alpha ~ 35 deg they overshoot into the
    infeasible states: the basin there really has gaps), or that lie within two cells of one
    (its thin intervals there are below the grid's resolution); and nothing in the basin that
    the model does not take there."""
    step, s, alpha, outcome, nxt, fp = slip_map
    basin = basins(s, outcome, nxt, fp, step=step, alpha_values=alpha)
    members = 0
    for k in np.flatnonzero(fp.stable):
        j = fp.column[k]
        rows = np.flatnonzero(basin[:, j] == k)
        members += len(rows)
        if not len(rows):
            continue
        span = np.arange(max(rows.min() - 2, 0), min(rows.max() + 3, len(s)))
        converges = model_converges(step, s[span], np.full(len(span), fp.alpha[k]),
                                    np.full(len(span), fp.s[k]))
        inside = basin[span, j] == k
        assert not (inside & ~converges).any(), (j, span[inside & ~converges])
        near_failure = np.convolve(~converges, np.ones(5), "same") > 0  # within two cells
        outline = (span >= rows.min()) & (span <= rows.max())
        holes = outline & ~inside & converges & ~near_failure
        assert not holes.any(), (j, span[holes])
    assert members > 150


def test_slip_branches_meet_at_the_fold(slip_map):
    """The drawn stable (solid) and unstable (dashed) branches end in one point beyond the
    grid's last column with two roots, and that point is the fold on the model: a fixed point
    with P' = 1, the same on every grid (SLIP's at 38.2505 deg, s = 0.40174)."""
    step, s, alpha, _, _, fp = slip_map
    lines = red_lines(fp, s, len(alpha))
    ends = {style: [(ln[1][k], ln[2][k]) for ln in lines if ln[0] == style for k in (0, -1)]
            for style in ("-", "--")}
    meet = [p for p in ends["-"] if any(abs(p[0] - q[0]) < 1e-9 and abs(p[1] - q[1]) < 1e-9
                                        for q in ends["--"])]
    assert meet, "the stable and unstable branches do not meet"
    a_deg, s_f = max(meet)  # the last meeting point in alpha (the flip at 35 deg is another)
    a_f = np.deg2rad(a_deg)
    nxt, out = step(np.array([[s_f, a_f], [s_f - 1e-5, a_f], [s_f + 1e-5, a_f]]))
    assert (out == OK).all() and abs(nxt[0, 0] - s_f) < 1e-9
    assert abs((nxt[2, 0] - nxt[1, 0]) / 2e-5 - 1) < 1e-3
    assert a_deg == pytest.approx(38.2505, abs=1e-4) and s_f == pytest.approx(0.40174, abs=1e-5)
    two_roots = [j for j in np.unique(fp.column) if (fp.column == j).sum() >= 2]
    last = max(j for j in two_roots if alpha[j] < a_f)
    assert a_f < alpha[last + 1]
    assert len(fp.fold_alpha) == 1
    assert abs(fp.fold_alpha[0] - a_f) < 1e-12 and abs(fp.fold_s[0] - s_f) < 1e-12
