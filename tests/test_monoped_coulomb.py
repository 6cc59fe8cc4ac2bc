"""The monoped's complete contact (``contact = "coulomb"``): the foot sticks, slides or
separates, impacts are frictional (Routh), and the flight controller may hold the foot on the
ground after liftoff. Checked against the independent numpy / scipy mechanics of
tests/monoped_reference.py (the KKT systems of a pinned and of a sliding foot), on the
issue's reproductions and over grids: complementarity at every switch, no energy gained
through a contact, slides that end where the slip velocity reaches zero and sticking holds.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import models.monoped as M
from models.base import FALL
from models.monoped import eom
from tests import monoped_reference as R

MU = 0.8
#: the no-slip reading whose rules the complete contact replaces (the default before model
#: version 8), and the complete contact without the slide limit (the contact mechanics alone)
NO_SLIP = M.Params(contact="unilateral", friction_mu=None)
COULOMB = dataclasses.replace(M.Params(), contact="coulomb", friction_mu=MU, max_slide=None)
CAUSE = {name: code for code, name in M.FAILURE_CAUSES.items()}
#: the no-slip readings' contact rules that the complete contact replaces
REPLACED = ("slip", "pulling_impulse", "contact_inconsistent", "liftoff_blocked")


def _grid(n: int) -> np.ndarray:
    vals = [np.linspace(a.lo, a.hi, n) * a.si_scale for a in M.AXES]
    return np.array(list(itertools.product(*vals)))


def _walk(params: M.Params, point) -> list[dict]:
    """The trace's events, each with the controller acting from it: ``torques`` (the
    reference's phase name for them), ``lam`` and ``rest``."""
    tr = M.trace(params, point, max_events=200)
    lam, torques, rest = 1.0, R.STANCE1, None
    out = []
    for ev in tr["events"]:
        if ev["kind"] == "touchdown" and rest is None:
            rest = (ev["z"][2], ev["z"][3])
        elif ev["kind"] == "bottom":
            lam = point[3]
        elif ev["kind"] == "liftoff":
            torques, rest = R.FLIGHT2, M.apex_pose(params)
        out.append({**ev, "lam": lam, "torques": torques, "rest": rest})
    return out


def _slip_velocity(params: M.Params, z: np.ndarray) -> float:
    return float((M.foot_jacobian(params, z[2], z[3]) @ z[4:])[0])


def _foot_accel(ref: R.Step, z: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    jd = np.array(eom.foot_jdot_qd(z[2], z[3], z[6], z[7], ref.P))
    return ref.J(z) @ qdd + jd


SAMPLE = _grid(7)[::3]  # 801 points over the whole grid


@pytest.fixture(scope="module")
def switches() -> list[tuple[dict, dict | None]]:
    """Every slip event (and the one before it) of the coulomb steps of SAMPLE."""
    found = []
    for point in SAMPLE:
        evs = _walk(COULOMB, point)
        prev = None
        for ev in evs:
            if ev["kind"] == "slip":
                found.append((ev, prev))
                prev = ev
            elif ev["kind"] == "touchdown":
                prev = None
    assert len(found) > 200
    return found


def test_every_chosen_mode_is_consistent_against_the_reference(switches):
    """At every switch the mode the kernel chose satisfies the LCP in the reference's own
    mechanics: f_n >= 0 with the normal acceleration 0, |f_t| <= mu f_n; sliding, f_t =
    -s mu f_n with the slide in its own direction; sticking, both accelerations 0."""
    ref = R.Step(COULOMB)
    weight = M.weight(COULOMB)
    for ev, _ in switches:
        z, s = ev["z"], ev["slip"]
        qdd, f = ref.contact_accel(z, ev["torques"], ev["lam"], ev["rest"], s, MU)
        a = _foot_accel(ref, z, qdd)
        tol = 1e-9 * weight
        assert f[1] >= -tol and abs(a[1]) <= 1e-9 * 9.81 * (1 + abs(qdd).max())
        assert abs(f[0]) <= MU * f[1] + tol
        v_t = _slip_velocity(COULOMB, z)
        if s == 0:
            assert abs(v_t) <= 1e-9 and abs(a[0]) <= 1e-6 * (1 + abs(qdd).max())
        else:
            assert abs(f[0] + s * MU * f[1]) <= tol
            assert s * v_t > 1e-9 or s * a[0] > -1e-9 * (1 + abs(qdd).max())


def test_a_slide_starts_at_the_cone_and_ends_where_sticking_holds(switches):
    """stick -> slide where the pinned force reaches the cone's edge, |f_t| = mu f_n; slide
    -> stick where the slip velocity is 0 and the pinned force lies inside the cone."""
    ref = R.Step(COULOMB)
    starts = stops = 0
    for ev, prev in switches:
        z = ev["z"]
        _, f = ref.contact_accel(z, ev["torques"], ev["lam"], ev["rest"], 0, MU)
        if prev is not None and prev["slip"] == 0 and ev["slip"] != 0:
            assert abs(abs(f[0]) - MU * f[1]) <= 1e-6 * max(1.0, f[1])
            assert np.sign(f[0]) == -ev["slip"]  # it slides against the force that held it
            starts += 1
        if prev is not None and prev["slip"] != 0 and ev["slip"] == 0:
            assert abs(_slip_velocity(COULOMB, z)) <= 1e-9
            assert f[1] > 0 and abs(f[0]) <= MU * f[1] * (1 + 1e-9)
            stops += 1
    assert starts > 20 and stops > 20


@pytest.mark.parametrize("slip", [1, -1])
def test_the_sliding_dynamics_agree_with_the_reference_kkt_system(switches, slip):
    """From states where the kernel slides, 10 ms of its fixed-step integration against
    scipy's DOP853 on the reference's KKT accelerations (a foot sliding with friction)."""
    ref = R.Step(COULOMB)
    starts = [ev for ev, _ in switches if ev["slip"] == slip][:5]
    assert starts
    for ev in starts:
        phase = {R.STANCE1: M.STANCE2 if ev["lam"] != 1.0 else M.STANCE1,
                 R.FLIGHT2: M.LIFTING}[ev["torques"]]
        zs, fs = M.integrate(COULOMB, ev["z"], phase, 0.01, 1e-4, ev["lam"], ev["rest"], slip)

        def rhs(t, z, ev=ev):
            qdd, _ = ref.contact_accel(z, ev["torques"], ev["lam"], ev["rest"], slip, MU)
            return np.concatenate([z[4:], qdd])

        sol = solve_ivp(rhs, (0.0, 0.01), ev["z"], method="DOP853", rtol=1e-12, atol=1e-12)
        assert np.allclose(zs[-1], sol.y[:, -1], rtol=0, atol=1e-8)
        _, f_end = ref.contact_accel(zs[-1], ev["torques"], ev["lam"], ev["rest"], slip, MU)
        assert np.allclose(fs[-1], f_end, rtol=1e-8, atol=1e-6)
        # while it slides (until its slip would reverse) the ground's power f . v_foot =
        # f_t v_t is never positive: no energy is gained through the contact
        v_t = np.array([_slip_velocity(COULOMB, z) for z in zs])
        # (and pressed on the ground: later the kernel's events would end the slide)
        sliding = np.cumprod((slip * v_t >= -1e-12) & (fs[:, 1] >= 0)).astype(bool)
        assert sliding[:5].all()
        assert (fs[sliding, 0] * v_t[sliding] <= 1e-9).all()


def test_no_frictional_impact_gains_energy_and_each_leaves_the_foot_on_the_ground():
    """The touchdowns of the no-slip reading, re-run as frictional impacts: kinetic energy
    never rises, the impulse lies in the cone with p_n >= 0, the foot's normal velocity is 0
    after it, and a sticking impact leaves its slip velocity 0."""
    base = NO_SLIP
    n = 0
    for point in SAMPLE[::4]:
        for ev in M.trace(base, point)["events"]:
            if ev["kind"] != "touchdown":
                continue
            z_post, p = ev["z"], ev["impulse"]
            Mq = M.mass_matrix(base, z_post[2], z_post[3])
            J = M.foot_jacobian(base, z_post[2], z_post[3])
            z = z_post.copy()
            z[4:] = z_post[4:] - np.linalg.solve(Mq, J.T @ p)  # the velocity before it
            after, imp = M.impact(COULOMB, z)
            before_T = 0.5 * z[4:] @ Mq @ z[4:]
            after_T = 0.5 * after[4:] @ Mq @ after[4:]
            assert after_T <= before_T * (1 + 1e-12) + 1e-12
            assert imp[1] >= 0 and abs(imp[0]) <= MU * imp[1] * (1 + 1e-12) + 1e-12
            v = J @ after[4:]
            assert abs(v[1]) <= 1e-9
            assert np.allclose(Mq @ (after[4:] - z[4:]), J.T @ imp, atol=1e-9)
            n += 1
    assert n > 100


def test_the_issues_liftoff_is_held_by_the_ground_instead_of_a_fall():
    """The issue's point: under the no-slip reading the step ends ``liftoff_blocked`` with the
    free foot accelerating into the ground under the flight controller; with the complete
    contact the ground holds the foot (stick or slide) until its normal force reaches 0."""
    point = (1.25, 2.0, math.radians(10), 1.2)
    tr = M.trace(NO_SLIP, point)
    assert tr["failure_cause"] == CAUSE["liftoff_blocked"]
    ref = R.Step(NO_SLIP)
    z = tr["events"][-1]["z"]
    assert ref.foot_accel(z, R.FLIGHT2, 1.0, M.apex_pose(NO_SLIP)) < -100.0
    evs = _walk(COULOMB, point)
    kinds = [e["kind"] for e in evs]
    lift = kinds.index("liftoff")
    assert kinds[lift + 1] == "slip"  # the foot stays on the ground, held by it
    assert evs[-1].get("cause") not in REPLACED
    held = evs[lift + 1]
    _, f = R.Step(COULOMB).contact_accel(held["z"], R.FLIGHT2, 1.0, held["rest"],
                                         held["slip"], MU)
    assert f[1] > 0


def test_the_issues_impulse_slip_becomes_a_slide_during_the_impact():
    """The issue's second point: with friction_mu = 1 the no-slip reading falls on an impulse
    outside the cone at the grazing second touchdown; the complete contact slides through it
    (the impact ends sliding) instead of counting a fall."""
    v = [a.si_values() for a in M.AXES]
    point = (v[0][2], v[1][12], v[2][10], v[3][14])
    assert M.trace(NO_SLIP, point)["outcome"] == 0
    limited = M.trace(dataclasses.replace(NO_SLIP, friction_mu=1.0), point)
    assert limited["outcome"] == FALL and limited["failure_cause"] == CAUSE["slip"]
    coulomb = dataclasses.replace(COULOMB, friction_mu=1.0)
    evs = M.trace(coulomb, point)["events"]
    assert not any(e.get("cause") in REPLACED for e in evs)
    sliding_impacts = [b for a, b in itertools.pairwise(evs)
                       if a["kind"] == "touchdown" and b["kind"] == "slip" and b["t"] == a["t"]
                       and b["slip"] != 0]
    assert sliding_impacts


def test_the_complete_contact_has_no_rule_failures_and_few_paradoxes():
    """Over a grid, none of the replaced rules decides a point, no step stalls, and the
    Painleve-type points (``contact_paradox``) are rare."""
    d = M.diagnostics(COULOMB, _grid(8))
    causes = d["failure_cause"].astype(int)
    for name in (*REPLACED, "stalled"):
        assert not (causes == CAUSE[name]).any(), name
    assert (causes == CAUSE["contact_paradox"]).mean() < 0.01
    assert (d["slide_distance"] > 0).mean() > 0.1  # the feet do slide


def test_the_complete_contact_needs_a_friction_coefficient():
    problems = M.check(dataclasses.replace(M.Params(), friction_mu=None))
    assert any("model.friction_mu" in p for p in problems)
    assert not M.check(COULOMB)


def test_the_default_is_the_complete_contact_with_a_rubber_foot_and_a_slide_limit():
    p = M.Params()
    assert (p.contact, p.friction_mu, p.max_slide) == ("coulomb", 0.8, 0.1)
    assert M.check(p) == []
    for bad in (0.0, -0.1, math.inf):
        problems = M.check(dataclasses.replace(p, max_slide=bad))
        assert len(problems) == 1 and problems[0].startswith("model.max_slide:")


def test_a_slide_longer_than_the_limit_is_a_fall_and_nothing_else_changes():
    """max_slide decides exactly the steps whose foot slides farther than it: those fall
    (``long_slide``), every other point keeps its outcome and next state bit for bit."""
    pts = _grid(7)
    free = M.diagnostics(COULOMB, pts)
    ns_free, _ = M.step(COULOMB, pts)
    for limit in (0.1, 0.02):
        lim = dataclasses.replace(COULOMB, max_slide=limit)
        d = M.diagnostics(lim, pts)
        ns, _ = M.step(lim, pts)
        far = free["slide_distance"] > limit
        assert far.sum() > 5
        assert np.all(d["outcome"][far] == FALL)
        assert np.all(d["failure_cause"][far] == CAUSE["long_slide"])
        assert np.all(d["slide_distance"][far] > limit)
        near = ~far
        assert np.array_equal(d["outcome"][near], free["outcome"][near])
        assert np.array_equal(ns[near], ns_free[near], equal_nan=True)


def test_a_leg_folded_at_an_interpolated_point_is_a_fall_not_a_division_by_zero():
    """At twice the default step the paper optimum's step from this grid point checks a
    Hermite-interpolated state whose knee is folded flat (foot at the hip, leg length 0): the
    virtual leg's direction is undefined there, the stance law must not divide by it."""
    v = [a.si_values() for a in M.AXES]
    point = np.array([[v[0][15], v[1][13], v[2][14], v[3][15]]])
    optimum = dataclasses.replace(M.Params(), stiffness=(8100.0, 5000.0, 900.0, -500.0))
    _, code = M.step(optimum, point, dt=2 * M.DT)
    assert code[0] == FALL
