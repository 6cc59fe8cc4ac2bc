"""SLIP and NSLIP apex maps against an independent reference and against exact physics.

Paper Appendix; the targets: docs/interpretations.md, 'Accuracy of the transition maps'.
``tests.reference`` integrates each point with scipy (DOP853, 1e-12) and event functions;
the kernels must reproduce it to 1e-8 in the next state and classify outcomes identically
away from outcome boundaries. Further tests check what can be derived by hand:
infeasibility, vertical bounces, symmetric fixed points, steep angles, scaling invariances,
the leg laws, and properties of the batch interface.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import brentq

from models import nslip, slip, spring_mass
from models.base import DEG, FALL, INFEASIBLE, OK, REVERSAL
from tests.reference import (
    apex_after_liftoff,
    leg,
    reference_batch,
    reference_step,
    stance,
    total_energy,
)

MODELS = (slip, nslip)
NEXT_STATE_TOL = 1e-8  # docs/interpretations.md, 'Accuracy of the transition maps'
BOUNDARY_EPS = 1e-6  # the same section: in s, and in radians of alpha


def _ids(model):
    return model.NAME


def _grid(n_s: int, n_alpha: int, alpha_lo=-10.0, alpha_hi=70.0) -> np.ndarray:
    """(s, alpha [rad]) points of linspace grids, both ends included."""
    s, a = np.meshgrid(np.linspace(0.0, 1.0, n_s),
                       np.linspace(alpha_lo, alpha_hi, n_alpha) * DEG, indexing="ij")
    return np.column_stack([s.ravel(), a.ravel()])


def _random_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.0, 1.0, n), rng.uniform(-10.0, 70.0, n) * DEG])


def _one(model, params, s, alpha, tol=1e-10):
    ns, code = model.step(params, np.array([[s, alpha]]), tol)
    return ns[0, 0], int(code[0])


def _near_boundary(params, s: float, alpha: float, outcome: int) -> bool:
    """True if the reference outcome differs from ``outcome`` at s +- eps or alpha +- eps."""
    neighbours = [(min(max(s + ds, 0.0), 1.0), alpha + da)
                  for ds, da in ((BOUNDARY_EPS, 0), (-BOUNDARY_EPS, 0),
                                 (0, BOUNDARY_EPS), (0, -BOUNDARY_EPS))]
    return any(reference_step(params, *pt)[1] != outcome for pt in neighbours)


def _compare_with_reference(model, params, points: np.ndarray) -> dict:
    """Kernel vs reference on ``points``: accuracy and outcome agreement, for assertions.

    A point whose outcomes disagree is excused only if it lies within BOUNDARY_EPS of an
    outcome boundary of the reference (some neighbour at +-eps in s or alpha has another
    reference outcome). Points whose outcomes agree need no such check, so the neighbours
    are only simulated for disagreeing points; ``skipped`` counts the excused points.
    """
    ns, code = model.step(params, points)
    rs, rc = reference_batch(params, points)
    both_ok = (code == OK) & (rc == OK)
    err = np.abs(ns[:, 0] - rs[:, 0])
    err[~both_ok] = 0.0
    worst = int(np.argmax(err))
    mismatch = np.flatnonzero(code != rc)
    near = [i for i in mismatch if _near_boundary(params, *points[i], int(rc[i]))]
    far = [i for i in mismatch if i not in near]
    return dict(code=code, ref_code=rc, both_ok=both_ok, err=err, worst=worst,
                far=far, skipped=near, points=points, next_s=ns, ref_next_s=rs)


@pytest.fixture(scope="module", params=MODELS, ids=_ids)
def grid_comparison(request):
    """25 x 25 grid over the default Q-space plus 100 random points, default parameters."""
    model = request.param
    points = np.concatenate([_grid(25, 25), _random_points(100, seed=2019)])
    return model, _compare_with_reference(model, model.Params(), points)


# --- 1. accuracy against the reference ---------------------------------------------------


def test_next_state_matches_reference(grid_comparison):
    model, c = grid_comparison
    assert c["both_ok"].sum() > 80, "too few ok points for a meaningful comparison"
    i = c["worst"]
    assert c["err"][i] <= NEXT_STATE_TOL, (
        f"{model.NAME}: next s differs by {c['err'][i]:.3e} at (s, alpha) = "
        f"({c['points'][i, 0]!r}, {c['points'][i, 1] / DEG!r} deg): kernel "
        f"{c['next_s'][i, 0]!r}, reference {c['ref_next_s'][i, 0]!r}")


def test_outcomes_match_reference_off_boundaries(grid_comparison):
    model, c = grid_comparison
    # every outcome kind of the model occurs on the test grid
    assert set(np.unique(c["ref_code"])) == {OK, INFEASIBLE, FALL, REVERSAL}
    bad = [(float(c["points"][i, 0]), float(c["points"][i, 1] / DEG),
            int(c["code"][i]), int(c["ref_code"][i])) for i in c["far"]]
    assert not bad, f"{model.NAME}: outcome (kernel, reference) differs off boundaries: {bad}"
    n = len(c["points"])
    assert len(c["skipped"]) < 0.02 * n, f"{len(c['skipped'])} of {n} boundary points excused"


@pytest.mark.parametrize("model", MODELS, ids=_ids)
@pytest.mark.parametrize("changes", [
    {"energy": 2000.0},
    {"energy": 1500.0, "mass": 70.0, "stiffness_factor": 1.15, "rest_length": 0.9},
], ids=["E2000", "other-params"])
def test_other_parameters_match_reference(model, changes):
    """The kernel follows its parameters (energy, mass, stiffness, length) like the reference."""
    changes = dict(changes)
    base = model.Params()
    if "stiffness_factor" in changes:
        changes["stiffness"] = base.stiffness * changes.pop("stiffness_factor")
    if model is nslip and "mass" in changes:
        changes["rest_angle_deg"] = 160.0
    params = dataclasses.replace(base, **changes)
    points = _random_points(100, seed=7)
    c = _compare_with_reference(model, params, points)
    assert c["both_ok"].sum() >= 8
    assert c["err"].max() <= NEXT_STATE_TOL, f"max next-s error {c['err'].max():.3e}"
    assert not c["far"], f"outcomes differ off boundaries at {points[c['far']]}"
    # and the map did change: the default parameters give other next states
    ns0, code0 = model.step(base, points)
    ok = (code0 == OK) & c["both_ok"]
    assert ok.sum() >= 5 and np.max(np.abs(ns0[ok, 0] - c["next_s"][ok, 0])) > 1e-3


# --- 2. convergence and energy -----------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_kernel_converges_with_tolerance(model):
    params = model.Params()
    points = _random_points(2000, seed=11)
    n10, c10 = model.step(params, points, 1e-10)
    n12, c12 = model.step(params, points, 1e-12)
    n6, c6 = model.step(params, points, 1e-6)
    assert np.sum(c10 != c12) <= 2, "outcomes depend on the tolerance beyond boundary points"
    ok = (c10 == OK) & (c12 == OK)
    assert ok.sum() > 250
    assert np.max(np.abs(n10[ok, 0] - n12[ok, 0])) <= 1e-9
    ok6 = (c6 == OK) & (c12 == OK)
    assert np.max(np.abs(n6[ok6, 0] - n12[ok6, 0])) <= 1e-5  # the tolerance is honoured


@pytest.mark.parametrize("model", MODELS, ids=_ids)
@pytest.mark.parametrize(("s", "alpha_deg"), [
    (0.8, 17.0), (0.6, 30.0), (0.95, 6.0), (0.5, 57.0), (0.3, 62.0), (1.0, 0.0)])
def test_reference_conserves_energy_in_stance(model, s, alpha_deg):
    """Kinetic + gravity + spring energy stays E along the reference stance (to 1e-8 rel.)."""
    params = model.Params()
    st = stance(params, s, alpha_deg * DEG, reversal_event=False)
    assert st.z is not None and st.z.shape[1] > 5
    e = total_energy(params, st.z)
    assert np.max(np.abs(e - params.energy)) <= 1e-8 * params.energy


# --- 3. infeasibility and touchdown rules ------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=_ids)
@pytest.mark.parametrize("energy", [1860.0, 2000.0])
def test_infeasible_exactly_where_foot_starts_under_ground(model, energy):
    params = dataclasses.replace(model.Params(), energy=energy)
    m, g, l_td = params.mass, params.gravity, model.touchdown_length(params)
    grid = _grid(201, 161)
    # points just above and below the infeasibility line y0 = l_td cos(alpha)
    a = np.linspace(-10.0, 70.0, 81) * DEG
    s_line = spring_mass.normalized_height(energy, m, g, l_td * np.cos(a))
    line = np.concatenate([np.column_stack([s_line * (1 - 1e-12), a]),
                           np.column_stack([s_line * (1 + 1e-12), a])])
    points = np.concatenate([grid, line])
    ns, code = model.step(params, points)
    y0 = spring_mass.apex_height(energy, m, g, points[:, 0])
    under = y0 < l_td * np.cos(points[:, 1])
    assert under[len(grid):].sum() == len(a)  # the line points straddle the line
    np.testing.assert_array_equal(code == INFEASIBLE, under)
    assert np.all(np.isnan(ns[under]))
    # feasible points whose leg extends at touchdown fall at once (alpha < 0, low drop)
    vx0 = spring_mass.apex_speed(energy, m, points[:, 0])
    vy_td = -np.sqrt(2.0 * g * np.maximum(y0 - l_td * np.cos(points[:, 1]), 0.0))
    extends = ~under & (-np.sin(points[:, 1]) * vx0 + np.cos(points[:, 1]) * vy_td >= 0.0)
    assert extends.sum() > 20
    assert np.all(code[extends] == FALL)


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_zero_height_is_infeasible(model):
    alphas = np.linspace(-10.0, 70.0, 161) * DEG
    ns, code = model.step(model.Params(), np.column_stack([np.zeros_like(alphas), alphas]))
    assert np.all(code == INFEASIBLE) and np.all(np.isnan(ns))


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_steep_angles_fall(model):
    """|alpha| >= 90 deg: the body reaches the ground before the foot."""
    alphas = np.array([-180.0, -120.0, -95.0, -90.001, 90.001, 95.0, 120.0, 180.0]) * DEG
    s, a = np.meshgrid(np.linspace(0.0, 1.0, 11), alphas, indexing="ij")
    points = np.column_stack([s.ravel(), a.ravel()])
    ns, code = model.step(model.Params(), points)
    assert np.all(code == FALL) and np.all(np.isnan(ns))
    assert all(reference_step(model.Params(), *pt)[1] == FALL for pt in points[::7])


# --- 4. hand-derivable cases -------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_vertical_bounce(model):
    """s = 1, alpha = 0: a vertical bounce back to the same height with xdot = 0: reversal."""
    params = model.Params()
    ns, code = _one(model, params, 1.0, 0.0)
    assert code == REVERSAL and np.isnan(ns)
    st = stance(params, 1.0, 0.0, reversal_event=False)  # the physics, ignoring the rule
    assert st.outcome == OK
    x, _, vx, vy = st.liftoff
    assert x == 0.0 and vx == 0.0
    assert vy == pytest.approx(-st.touchdown[3], rel=1e-9)
    assert apex_after_liftoff(params, st.liftoff) == pytest.approx(1.0, abs=1e-9)
    if model is slip:  # harmonic stance: analytic duration
        m, g, k = params.mass, params.gravity, params.stiffness
        w = np.sqrt(k / m)
        t_stance = 2.0 * (np.pi - np.arctan2(-st.touchdown[3] / w, m * g / k)) / w
        assert st.t[-1] - st.t[0] == pytest.approx(t_stance, rel=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=_ids)
@pytest.mark.parametrize("s", [0.6, 0.8, 0.9])
def test_symmetric_fixed_point(model, s):
    """alpha* with P(s, alpha*) = s (root of the kernel): the reference agrees, and the
    stance is symmetric (liftoff angle = alpha*, velocities mirrored)."""
    params = model.Params()
    alphas = np.linspace(5.0, 40.0, 141) * DEG
    ns, code = model.step(params, np.column_stack([np.full_like(alphas, s), alphas]))
    d = ns[:, 0] - s
    i = np.flatnonzero((code[:-1] == OK) & (code[1:] == OK) & (np.sign(d[:-1]) != np.sign(d[1:])))
    assert i.size >= 1, "no fixed point bracketed"
    a_star = brentq(lambda a: _one(model, params, s, a)[0] - s, alphas[i[0]], alphas[i[0] + 1],
                    xtol=1e-15, rtol=1e-15)
    next_ref, code_ref = reference_step(params, s, a_star)
    assert code_ref == OK
    assert abs(next_ref - s) <= 1e-9
    st = stance(params, s, a_star)
    x, y, vx, vy = st.liftoff
    assert abs(np.arctan2(x, y) - a_star) <= 1e-8
    assert vx == pytest.approx(st.touchdown[2], abs=1e-8)
    assert vy == pytest.approx(-st.touchdown[3], abs=1e-8)


# --- 5. properties of the batch interface ------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_output_types_and_nan_pattern(model):
    points = np.concatenate([_grid(41, 41), _random_points(500, seed=3)])
    ns, code = model.step(model.Params(), points)
    assert ns.shape == (len(points), 1) and ns.dtype == np.float64
    assert code.shape == (len(points),) and code.dtype == np.int8
    assert set(np.unique(code)) <= {OK, INFEASIBLE, FALL, REVERSAL}
    np.testing.assert_array_equal(np.isfinite(ns[:, 0]), code == OK)


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_deterministic_and_no_cross_talk(model):
    params = model.Params()
    points = np.concatenate([_grid(21, 21), _random_points(200, seed=5)])
    ns1, c1 = model.step(params, points)
    ns2, c2 = model.step(params, points)
    assert ns1.tobytes() == ns2.tobytes() and c1.tobytes() == c2.tobytes()
    perm = np.random.default_rng(0).permutation(len(points))
    ns3, c3 = model.step(params, points[perm])
    assert ns3.tobytes() == ns1[perm].tobytes() and c3.tobytes() == c1[perm].tobytes()
    for k in range(0, len(points), 7):  # point by point equals the batch
        nk, ck = model.step(params, points[k:k + 1])
        assert ck[0] == c1[k] and nk[0].tobytes() == ns1[k].tobytes()


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_next_state_in_state_space(model):
    """Energy is conserved and xdot > 0 at an ok apex, so 0 < s' <= 1."""
    ns, code = model.step(model.Params(), _grid(101, 101))
    ok = code == OK
    assert ok.sum() > 1000
    assert np.all(ns[ok, 0] > 0.0) and np.all(ns[ok, 0] <= 1.0 + 1e-12)


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_scaling_invariances(model):
    """Dimensionless maps: the same s' after scaling mass (m, stiffness, E by 3.7) or length
    (Froude: l0 by 1.3, E by 1.3, k by 1/1.3 for SLIP and c by 1.3 for NSLIP)."""
    params = model.Params()
    points = _random_points(1000, seed=13)
    ns, code = model.step(params, points)
    ok = code == OK
    lam, L = 3.7, 1.3
    heavy = dataclasses.replace(params, mass=lam * params.mass, stiffness=lam * params.stiffness,
                                energy=lam * params.energy)
    c_scale = 1.0 / L if model is slip else L
    big = dataclasses.replace(params, rest_length=L * params.rest_length,
                              stiffness=c_scale * params.stiffness, energy=L * params.energy)
    for scaled in (heavy, big):
        ns_q, code_q = model.step(scaled, points)
        assert np.sum(code_q != code) <= 1
        both = ok & (code_q == OK)
        assert np.max(np.abs(ns_q[both, 0] - ns[both, 0])) <= 1e-9


# --- 6. leg laws -------------------------------------------------------------------------


def kernel_force(law, l, p0, p1, p2, mass):
    """The force the stance kernel itself uses (its acceleration F / (m l) times m l), for a
    hip at height l above the foot and the knee angle consistent with l."""
    P = spring_mass._law_constants(law, p0, p1, p2, mass, 9.81)
    beta = 2.0 * np.arcsin(l / p2) if law == spring_mass.KNEE else 0.0
    accel, _ = spring_mass._accel(P, 0.0, l, 0.0, 0.0, beta)
    return accel * mass * l


def test_slip_leg():
    p = slip.Params()
    assert slip.touchdown_length(p) == p.rest_length
    for l in (0.3, 0.7, 0.95, 1.0):
        f = kernel_force(spring_mass.LINEAR, l, p.stiffness, p.rest_length, 0.0, p.mass)
        assert f == pytest.approx(p.stiffness * (p.rest_length - l), rel=1e-14, abs=1e-12)


def test_nslip_touchdown_length():
    l_r = nslip.touchdown_length(nslip.Params())
    assert abs(l_r - 0.9961946980917455) <= 1e-15
    assert abs(l_r - np.sin(85.0 * DEG)) <= 1e-15


def test_nslip_leg_force():
    p = nslip.Params()
    c, beta0, l0 = p.stiffness, p.rest_angle_deg * DEG, p.rest_length
    l_r = nslip.touchdown_length(p)

    def knee_force(l):
        return kernel_force(spring_mass.KNEE, l, c, beta0, l0, p.mass)

    assert abs(knee_force(l_r)) <= 1e-9  # at rest at l_r
    below = l_r - np.array([0.5, 0.2, 0.05, 1e-3, 1e-6, 1e-9])
    assert all(knee_force(l) > 0.0 for l in below)  # pushes when compressed
    above = l_r + (l0 - l_r) * np.array([1e-3, 0.1, 0.5, 0.9, 0.999])
    assert all(knee_force(l) < 0.0 for l in above)  # and changes sign past l_r
    spec = leg(p).force  # 4 l c (beta0 - beta) / (l0^2 sin beta), beta = arccos(1 - 2 l^2/l0^2)
    for l in (0.2, 0.5, 0.8, 0.95, 0.99):
        beta = np.arccos(1.0 - 2.0 * l * l / l0**2)
        half_form = c * (beta0 - beta) / (0.5 * l0 * np.cos(0.5 * beta))
        assert knee_force(l) == pytest.approx(spec(l), rel=1e-12)
        assert knee_force(l) == pytest.approx(half_form, rel=1e-12)


def test_nslip_knee_angle_rate_is_the_derivative_of_the_knee_angle():
    """The kernel carries beta = 2 asin(l / l0) along as a state: its rate must be d/dt of it."""
    p = nslip.Params()
    P = spring_mass._law_constants(spring_mass.KNEE, p.stiffness, p.rest_angle_deg * DEG,
                                   p.rest_length, p.mass, p.gravity)
    x, y, vx, vy, dt = -0.3, 0.85, 1.7, -2.1, 1e-6

    def beta(t):
        return 2.0 * np.arcsin(np.hypot(x + vx * t, y + vy * t) / p.rest_length)

    _, rate = spring_mass._accel(P, x, y, vx, vy, beta(0.0))
    assert rate == pytest.approx((beta(dt) - beta(-dt)) / (2 * dt), rel=1e-8)


# --- 7. the kernel's own stance: liftoff states -----------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_kernel_conserves_energy_through_stance(model):
    """At liftoff the spring is at rest: m g y + m |v|^2 / 2 must equal E (<= 1e-8 relative)."""
    params = model.Params()
    pts = np.array([[s, a * DEG] for s in np.linspace(0.3, 0.99, 12)
                    for a in np.linspace(-5, 65, 12)])
    state, code = model.liftoff(params, pts)
    ok = code == OK
    assert ok.sum() > 20
    x, y, vx, vy = state[ok, :4].T
    energy = params.mass * (params.gravity * y + 0.5 * (vx**2 + vy**2))
    assert np.max(np.abs(energy / params.energy - 1.0)) <= 1e-8
    l_lo = np.hypot(x, y)  # and liftoff is exactly at the touchdown length
    assert np.max(np.abs(l_lo - model.touchdown_length(params))) <= 1e-12


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_kernel_liftoff_state_matches_reference(model):
    params = model.Params()
    rng = np.random.default_rng(7)
    pts = np.c_[rng.uniform(0.45, 0.95, 40), rng.uniform(0, 50, 40) * DEG]
    state, code = model.liftoff(params, pts)
    checked = 0
    for (s, a), z, c in zip(pts, state, code, strict=True):
        st = stance(params, s, a)
        assert c == st.outcome
        if c == OK:
            np.testing.assert_allclose(z[:4], st.liftoff, rtol=0, atol=1e-8)
            assert z[4] == pytest.approx(st.t[-1], abs=1e-8)
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("model", MODELS, ids=_ids)
def test_kernel_vertical_bounce_lifts_off_straight_up(model):
    """s = 1, alpha = 0: the kernel's liftoff is straight above the foot, with the touchdown
    speed mirrored upward."""
    params = model.Params()
    state, code = model.liftoff(params, np.array([[1.0, 0.0]]))
    assert code[0] == OK
    x, y, vx, vy, _ = state[0]
    l_td = model.touchdown_length(params)
    y0 = params.energy / (params.mass * params.gravity)
    assert x == 0.0 and vx == 0.0
    assert y == pytest.approx(l_td, abs=1e-12)
    assert vy == pytest.approx(np.sqrt(2 * params.gravity * (y0 - l_td)), rel=1e-9)


def test_nslip_step_down_of_s_v_at_3100_J_is_the_models_not_the_grids():
    """fig:stepdown: S_V loses every state above s = 0.5 between 3000 and 3100 J. That is the
    model: at s = 0.6 a window of non-failing angles of attack (about 40.8-41.1 deg) is left at
    3050 J and none at 3100 J, at 0.01 deg resolution over every angle from -89 to 89 deg
    (the body reaches the ground in stance), so no finer action grid brings it back."""
    alpha = np.deg2rad(np.linspace(-89.0, 89.0, 17801))
    points = np.stack([np.full_like(alpha, 0.6), alpha], axis=1)
    _, before = nslip.step(nslip.Params(energy=3050.0), points)
    _, after = nslip.step(nslip.Params(energy=3100.0), points)
    window = np.rad2deg(alpha[before == 0])
    assert len(window) > 10 and 40.5 < window.min() < window.max() < 41.5
    assert not (after == 0).any()
    assert (after == FALL).mean() > 0.99  # the body on the ground, not a reversal
