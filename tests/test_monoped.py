"""The planar monoped: mechanics, impact, kinematics, contact, friction, flight control,
convergence, outcomes, and the kernel against an independent scipy reference.

Energy and momentum checks run the model's own integrator (``monoped.integrate``: one phase,
fixed steps, no events) with the controller switched off through the parameters, and the
event log of whole steps (``monoped.trace``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from models import monoped as mp
from models.base import DEG, FALL, INFEASIBLE, OK, REVERSAL
from tests.monoped_reference import Step

DATA = Path(__file__).resolve().parent / "data"
OPTIMUM = (8100.0, 5000.0, 900.0, -500.0)  # the paper's optimized compliance
V3_READING = {"contact": "bilateral_until_bottom", "flight_control": "pd"}

P = mp.Params(contact="unilateral", friction_mu=None)  # the no-slip reading these tests pin
PASSIVE = dataclasses.replace(P, hip_kp=0.0, hip_kd=0.0, knee_kp=0.0, knee_kd=0.0,
                              stiffness=(0.0, 0.0, 0.0, 0.0), flight_control="pd")
SPRING_ONLY = dataclasses.replace(P, stiffness=(8000.0, 0.0, 0.0, 0.0))  # K = 0, k_v only
MASS = P.base_mass + P.thigh_mass + P.shank_mass


def _com(zs: np.ndarray) -> np.ndarray:
    """Centre of mass (x, y) of states (n, 8)."""
    x, y, th, tk = zs[:, 0], zs[:, 1], zs[:, 2], zs[:, 3]
    l1, l2 = P.thigh_length, P.shank_length
    kx, ky = x + l1 * np.sin(th), y - l1 * np.cos(th)
    c1 = (x + 0.5 * l1 * np.sin(th), y - 0.5 * l1 * np.cos(th))
    c2 = (kx + 0.5 * l2 * np.sin(th + tk), ky - 0.5 * l2 * np.cos(th + tk))
    return np.column_stack([
        (P.base_mass * x + P.thigh_mass * c1[0] + P.shank_mass * c2[0]) / MASS,
        (P.base_mass * y + P.thigh_mass * c1[1] + P.shank_mass * c2[1]) / MASS])


def _pinned_state(th: float, tk: float, thd: float, tkd: float) -> np.ndarray:
    """A state whose foot velocity is zero (base velocity = -J_leg thd)."""
    J = mp.foot_jacobian(P, th, tk)
    vx, vy = -(J[:, 2:] @ np.array([thd, tkd]))
    return np.array([0.0, 0.9, th, tk, vx, vy, thd, tkd])


def _leg(zs: np.ndarray) -> np.ndarray:
    feet = np.array([mp.foot_position(P, z) for z in zs])
    return np.hypot(feet[:, 0] - zs[:, 0], feet[:, 1] - zs[:, 1])


def test_passive_flight_conserves_energy_and_com_falls_with_g():
    z0 = np.array([0.0, 1.5, 0.4, -0.9, 1.2, 0.8, 3.0, -5.0])
    zs, f = mp.integrate(PASSIVE, z0, mp.FLIGHT2, 1.0, 2e-3)
    e = mp.energy(PASSIVE, zs)
    assert np.max(np.abs(e - e[0])) <= 1e-9 * abs(e[0])
    t = np.linspace(0.0, 1.0, zs.shape[0])
    com = _com(zs)
    # the COM is ballistic: x linear, y parabolic with -g (internal motion is free)
    cx = np.polyfit(t, com[:, 0], 2)
    cy = np.polyfit(t, com[:, 1], 2)
    assert abs(cx[0]) < 1e-9 and abs(cy[0] + P.gravity / 2) < 1e-9
    assert np.all(f == 0.0)
    assert np.ptp(zs[:, 2]) > 0.5  # the leg really swung


def test_passive_pinned_stance_conserves_energy_and_keeps_the_foot_still():
    z0 = _pinned_state(0.5, -1.2, 2.0, -3.0)
    zs, f = mp.integrate(PASSIVE, z0, mp.STANCE1, 0.3, 1e-3)
    e = mp.energy(PASSIVE, zs)
    assert np.max(np.abs(e - e[0])) <= 1e-9 * abs(e[0])
    feet = np.array([mp.foot_position(PASSIVE, z) for z in zs])
    assert np.max(np.abs(feet - feet[0])) < 1e-9
    assert np.ptp(zs[:, 1]) > 0.05  # the base really moved


def test_virtual_spring_energy_is_conserved():
    z0 = _pinned_state(0.45, -1.1, 1.0, -2.0)
    zs, _ = mp.integrate(SPRING_ONLY, z0, mp.STANCE1, 0.3, 1e-3, lam=1.0)
    k_v, l0 = SPRING_ONLY.stiffness[0], SPRING_ONLY.rest_length
    e = mp.energy(SPRING_ONLY, zs) + 0.5 * k_v * (_leg(zs) - l0) ** 2
    assert np.max(np.abs(e - e[0])) <= 1e-9 * abs(e[0])
    assert np.ptp(_leg(zs)) > 0.02  # the spring really worked


def test_impact_stops_the_foot_and_satisfies_the_impulse_equation():
    rng = np.random.default_rng(1)
    for _ in range(5):
        z = np.concatenate([[0.0, 0.9], rng.uniform([0.2, -1.5], [0.7, -0.5]),
                            rng.uniform(-3.0, 3.0, 4)])
        zp, lam = mp.impact(P, z)
        J = mp.foot_jacobian(P, z[2], z[3])
        M = mp.mass_matrix(P, z[2], z[3])
        assert np.allclose(zp[:4], z[:4], rtol=0, atol=0)
        assert np.max(np.abs(J @ zp[4:])) < 1e-12
        assert np.allclose(M @ (zp[4:] - z[4:]), J.T @ lam, rtol=0, atol=1e-10)


@pytest.mark.parametrize("knee", ["forward", "backward"])
def test_inverse_kinematics_round_trips(knee):
    p = dataclasses.replace(P, knee=knee)
    for L in (0.3, 0.6, 0.85, 0.99):
        for alpha in (-0.5, 0.0, 0.3, 45 * DEG):
            th, tk = mp.inverse_kinematics(p, L, alpha)
            fx, fy = mp.foot_position(p, (0.0, 0.0, th, tk))
            assert math.hypot(fx, fy) == pytest.approx(L, abs=1e-12)
            assert math.atan2(fx, -fy) == pytest.approx(alpha, abs=1e-12)
            assert (tk < 0) == (knee == "forward")


def test_alpha_zero_pose():
    th, tk = mp.apex_pose(P)
    assert th / DEG == pytest.approx(31.79, abs=5e-3)
    assert tk / DEG == pytest.approx(-63.58, abs=5e-3)


def _grid_sample(n: int, seed: int) -> np.ndarray:
    axes = [a.si_values() for a in mp.AXES]
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.choice(v, n) for v in axes])


def test_convergence_table():
    """Next states at DT and 2 DT vs a reference at DT / 16 (docs/interpretations.md,
    'Accuracy of the transition maps': median <= 1e-8, max <= 1e-5), the outcomes identical,
    and the error falling at the method's order."""
    pts = _grid_sample(600, 7)
    ref, c_ref = mp.step(P, pts, dt=mp.DT / 16)
    errs = {}
    for dt in (mp.DT, 2 * mp.DT):
        ns, c = mp.step(P, pts, dt=dt)
        ok = (c == OK) & (c_ref == OK)
        errs[dt] = np.max(np.abs(ns[ok] - ref[ok]), axis=1)
        if dt == mp.DT:
            assert np.array_equal(c, c_ref)
            assert ok.sum() >= 20
    e1, e2 = errs[mp.DT], errs[2 * mp.DT]
    assert np.median(e1) <= 1e-8 and np.max(e1) <= 1e-5
    assert np.median(e2) >= 30 * np.median(e1)  # 8th order: 2^8 = 256 in theory


@pytest.mark.parametrize(("point", "outcome", "reading"), [
    ((0.85, 1.0, 10.0, 1.5), INFEASIBLE, {}),  # y <= l0: the foot would start in the ground
    ((0.70, 1.0, 10.0, 1.5), INFEASIBLE, {}),
    ((1.00, 0.0, 45.0, 1.0), REVERSAL, {}),  # standing still, the leg swings forward: pushed back
    ((0.9447, 2.0526, 2.3684, 1.5), FALL, {}),  # fast and low, steep leg: the knee hits the ground
    ((0.9921, 1.5789, 4.7368, 1.5), mp.KNEE_FLIP, V3_READING),
    ((0.9921, 1.5789, 4.7368, 1.5), FALL, {}),  # unilateral: it detaches and cannot leave
])
def test_hand_picked_outcomes(point, outcome, reading):
    y, xd, alpha, lam = point
    params = dataclasses.replace(P, **reading)
    ns, c = mp.step(params, np.array([[y, xd, alpha * DEG, lam]]))
    assert c[0] == outcome
    assert np.all(np.isnan(ns[0]))
    cause = mp.trace(params, np.array([y, xd, alpha * DEG, lam]))["failure_cause"]
    expected = {INFEASIBLE: "none", REVERSAL: "reversal", mp.KNEE_FLIP: "knee_flip"}.get(
        outcome, "knee_ground" if xd > 2.0 else "contact_inconsistent")
    assert mp.FAILURE_CAUSES[int(cause)] == expected


DETACHING = np.array([0.89736842, 2.05263158, 0.53737769, 1.0])  # detaches at the impact


def test_a_bounce_in_place_and_the_batch_interface():
    pts = np.array([DETACHING, [1.2, 2.0, 20 * DEG, 1.5], [0.8, 1.0, 0.0, 1.0]])
    ns, c = mp.step(P, pts)
    assert ns.shape == (3, 2) and ns.dtype == np.float64 and c.dtype == np.int8
    assert list(c) == [OK, OK, INFEASIBLE]
    assert np.all(np.isfinite(ns[:2])) and np.all(ns[:2, 1] > 0)
    d = mp.diagnostics(P, pts)
    assert set(d) == {"outcome", *mp.DIAGNOSTICS}
    assert np.array_equal(d["outcome"], c)
    assert abs(d["touchdown_angle_error"][1]) < DEG  # computed torque tracks (a high apex)
    assert np.all(d["max_friction_ratio"][:2] > 0) and np.isnan(d["max_friction_ratio"][2])
    assert d["contacts"][0] == 2.0 and d["contacts"][2] == 0.0
    assert list(d["failure_cause"]) == [0, 0, 0]
    empty_ns, empty_c = mp.step(P, np.empty((0, 4)))
    assert empty_ns.shape == (0, 2) and empty_c.shape == (0,)
    # a single point gives the same answer alone as in a batch
    ns1, c1 = mp.step(P, pts[1:2])
    assert np.array_equal(ns1, ns[1:2]) and c1[0] == c[1]


def _virtual_energy(params: mp.Params, z: np.ndarray) -> float:
    """Mechanical energy plus the virtual spring's 1/2 k_v (l - l0)^2 (K = 0)."""
    leg = np.hypot(*(mp.foot_position(params, z) - z[:2]))
    return float(mp.energy(params, z)) + 0.5 * params.stiffness[0] * (
        leg - params.rest_length) ** 2


def test_a_step_that_detaches_at_the_impact_keeps_its_books():
    """Unilateral contact: right after the first impact the pinned foot would need f_y < 0, so
    it leaves the ground and lands again. With lambda = 1, K = 0 and no saturation the stance
    torques are the virtual spring's, a potential force: E + V is constant across the air phase
    and the second stance, and each plastic impact loses exactly Kelvin's 1/2 dqd^T M dqd."""
    tr = mp.trace(P, DETACHING)
    assert tr["outcome"] == OK and tr["saturated_time"] == 0.0 and tr["contacts"] == 2
    kinds = [e["kind"] for e in tr["events"]]
    assert kinds == ["touchdown", "detach", "touchdown", "bottom", "liftoff", "apex"]
    td1, detach, td2, bottom, liftoff, _ = tr["events"]
    assert detach["t"] == td1["t"] < td2["t"]  # it detached at the impact itself
    # the pinned solution right after the first impact pulls on the foot: the diagnostic
    _, f = mp.integrate(P, td1["z"], mp.STANCE1, 1e-9, 1e-9, rest=tuple(td1["z"][2:4]))
    assert f[0, 1] < -1.0 and tr["min_normal_force"] == pytest.approx(f[0, 1], rel=1e-9)
    pre = []
    for ev in (td1, td2):
        z = ev["z"]
        M, J = mp.mass_matrix(P, z[2], z[3]), mp.foot_jacobian(P, z[2], z[3])
        assert np.max(np.abs(J @ z[4:])) < 1e-12  # the foot stops
        assert ev["impulse"][1] > 0.0  # and the ground pushes
        zm = z.copy()
        zm[4:] = z[4:] - np.linalg.solve(M, J.T @ ev["impulse"])  # the state before it
        dq = zm[4:] - z[4:]
        loss = _virtual_energy(P, zm) - _virtual_energy(P, z)
        assert loss == pytest.approx(0.5 * dq @ M @ dq, rel=1e-9) and loss > 0.0
        pre.append(zm)
    e_air = _virtual_energy(P, detach["z"])
    assert _virtual_energy(P, pre[1]) == pytest.approx(e_air, rel=1e-9)
    e_stance = _virtual_energy(P, td2["z"])
    for ev in (bottom, liftoff):
        assert _virtual_energy(P, ev["z"]) == pytest.approx(e_stance, rel=1e-9)
    foot = mp.foot_position(P, td2["z"])  # lands where it left, less the tolerance
    assert foot[1] == pytest.approx(-mp.FOOT_TOLERANCE, abs=1e-12) and liftoff["z"][5] > 0.0
    assert np.allclose(mp.foot_position(P, liftoff["z"]), foot, atol=1e-9)  # pinned throughout


def test_bilateral_reading_reproduces_the_earlier_kernel():
    """``contact=bilateral_until_bottom flight_control=pd`` at the earlier step dt = 0.02 s is
    the earlier kernel (v3, numbers pinned in tests/data): its next states to 1e-11 (bit for bit
    until events were located to 1e-13 of a step instead of 1e-15) and its outcomes, except
    where the flight-2 ground check (not made before) finds the foot below the ground, and where
    v3 stayed in torque saturation after a torque grazed the limit (a bug fixed since: 134 of
    the optimum's 160,000 points on 20^4, none of the baseline's)."""
    data = np.load(DATA / "monoped_v3.npz")
    for label, k in (("baseline", (8000.0, 0.0, 0.0, 0.0)), ("optimum", OPTIMUM)):
        params = dataclasses.replace(P, stiffness=k, **V3_READING)
        ns, c = mp.step(params, data["points"], dt=0.02)
        d = mp.diagnostics(params, data["points"], dt=0.02)
        old_c, old_ns = data[f"{label}_outcome"], data[f"{label}_next_state"]
        new_check = np.isin(d["failure_cause"], [12, 13])  # foot_ground, liftoff_blocked
        assert np.all(old_c[new_check] == OK) and np.all(c[new_check] == FALL)
        same = (c == old_c) & (c == OK)
        ok = (c == OK) | (old_c == OK)
        assert same.sum() > 250 and np.max(np.abs(ns[same] - old_ns[same])) < 1e-11
        changed = ~new_check & ((c != old_c) | (ok & ~same))
        assert not changed.any()  # (the grazing-saturation points are not in this sample)
    assert new_check.sum() > 0  # (the optimum's foot dips in flight 2)


def _friction_demand(d: dict[str, np.ndarray]) -> np.ndarray:
    return np.fmax(np.nan_to_num(d["max_friction_ratio"], nan=0.0),
                   np.nan_to_num(d["max_impulse_ratio"], nan=0.0))


@pytest.mark.parametrize(("mu", "k"), [(1.0, (8000.0, 0.0, 0.0, 0.0)), (0.6, OPTIMUM)])
def test_friction_changes_the_outcome_exactly_where_the_loaded_ratio_exceeds_mu(mu, k):
    """With a friction limit the step slips exactly where the friction the foot needs (the
    loaded |f_x / f_y| of the free-friction step, or an impulse's |p_x / p_y|) exceeds mu,
    and nowhere else: below mu every outcome and next state is unchanged bit for bit."""
    pts = np.load(DATA / "monoped_v3.npz")["points"]
    free = dataclasses.replace(P, stiffness=k)
    ns0, c0, d0 = mp.step_diagnostics(free, pts)
    ns1, c1, d1 = mp.step_diagnostics(dataclasses.replace(free, friction_mu=mu), pts)
    need = _friction_demand(d0)
    below, above = need < mu * (1 - 1e-3), need > mu * (1 + 1e-3)
    assert below.sum() > 100 and above.sum() > 100 and (~below & ~above).mean() < 0.01
    assert np.array_equal(c1[below], c0[below])
    assert np.array_equal(ns1[below & (c0 == OK)], ns0[below & (c0 == OK)])
    cause = d1["failure_cause"][above]
    pulled = ~np.isfinite(d0["max_impulse_ratio"][above])  # p_y < 0: pulls before it slips
    assert np.all(c1[above] == FALL)
    assert np.all(cause[~pulled] == 8) and np.all(np.isin(cause[pulled], [8, 9]))


def test_friction_limit_of_one_leaves_a_viable_baseline():
    from pipeline.algorithms.grid import Grid
    from pipeline.algorithms.lookup import successor_corners
    from pipeline.stages.viable.algorithm import viable_sets

    axes = tuple(dataclasses.replace(a, n=10) for a in mp.AXES)
    grid = Grid(axes)
    ns, c = mp.step(dataclasses.replace(P, friction_mu=1.0),
                    grid.points(tuple(slice(None) for _ in axes)))
    corners = successor_corners(ns.reshape(*grid.shape, 2),
                                [a.si_values() for a in grid.state_axes])
    assert viable_sets(c.reshape(grid.shape), corners, 2).q_v.mean() > 0.0


def test_computed_torque_makes_each_joint_a_damped_oscillator():
    """Flight with computed torque (unsaturated): th_des - th obeys e'' = -kp e - kd e' per
    joint, whatever the coupling of the floating base; the gains are 1/s^2 and 1/s."""
    rest = mp.inverse_kinematics(P, P.rest_length, 30 * DEG)
    z0 = np.array([0.0, 1.5, rest[0] - 0.1, rest[1] + 0.05, 1.0, -0.5, 0.3, -0.2])
    zs, _ = mp.integrate(P, z0, mp.FLIGHT1, 0.3, 1e-3, rest=rest)
    t = np.linspace(0.0, 0.3, zs.shape[0])
    for j, (kp, kd) in enumerate(((P.hip_kp, P.hip_kd), (P.knee_kp, P.knee_kd))):
        lam = np.roots([1.0, kd, kp])  # e = a exp(l1 t) + b exp(l2 t)
        e0, de0 = rest[j] - z0[2 + j], -z0[6 + j]
        a, b = np.linalg.solve([[1.0, 1.0], lam], [e0, de0])
        exact = np.real(a * np.exp(lam[0] * t) + b * np.exp(lam[1] * t))
        assert np.max(np.abs((rest[j] - zs[:, 2 + j]) - exact)) < 1e-9


def test_flight_control_readings_track_as_measured():
    """Touchdown-angle error over the feasible points of a 10^4 grid: computed torque tracks
    the action (median below 1 deg), the PD reading in Nm/rad does not (several deg)."""
    axes = tuple(dataclasses.replace(a, n=10) for a in mp.AXES)
    from pipeline.algorithms.grid import Grid

    pts = Grid(axes).points(tuple(slice(None) for _ in axes))
    med = {}
    for fc in mp.FLIGHT_CONTROLS:
        err = mp.diagnostics(dataclasses.replace(P, flight_control=fc), pts)[
            "touchdown_angle_error"]
        med[fc] = np.median(np.abs(err[np.isfinite(err)])) / DEG
    assert med["computed_torque"] < 1.0 < 3.0 < med["pd"]


@pytest.mark.parametrize("phase", [mp.AIR1, mp.AIR2])
def test_air_phases_move_the_free_leg_under_the_virtual_spring(phase):
    """Foot off the ground, stance torques (lambda = 1, K = 0, unsaturated): the virtual
    spring is a potential force, so E + V is conserved, and the centre of mass falls with g
    (the torques are internal)."""
    th, tk = mp.inverse_kinematics(P, 0.8, 0.2)
    z0 = np.array([0.0, 1.2, th, tk, 1.0, -0.5, 1.0, -2.0])
    zs, f = mp.integrate(P, z0, phase, 0.2, 1e-3, rest=(th, tk))
    e = np.array([_virtual_energy(P, z) for z in zs])
    assert np.max(np.abs(e - e[0])) <= 1e-9 * abs(e[0]) and np.all(f == 0.0)
    assert np.ptp(_leg(zs)) > 0.01  # the spring really worked
    t = np.linspace(0.0, 0.2, zs.shape[0])
    assert abs(np.polyfit(t, _com(zs)[:, 1], 2)[0] + P.gravity / 2) < 1e-8


def test_apex_diagnostics_measure_the_leg_at_the_apex():
    """A high apex leaves flight 2 time to settle the leg within the tolerance; the low,
    detaching step does not (its deviation is reported, not reset silently)."""
    pose = mp.apex_pose(P)
    for point, settled in ((DETACHING, False), (np.array([1.2, 2.0, 20 * DEG, 1.5]), True)):
        tr = mp.trace(P, point)
        z = tr["events"][-1]["z"]
        assert tr["events"][-1]["kind"] == "apex" and abs(z[5]) < 1e-12
        assert tr["apex_pose_error"] == max(abs(z[2] - pose[0]), abs(z[3] - pose[1]))
        assert tr["apex_rate_error"] == max(abs(z[6]), abs(z[7]))
        within = (tr["apex_pose_error"] <= mp.APEX_TOLERANCE[0]
                  and tr["apex_rate_error"] <= mp.APEX_TOLERANCE[1])
        assert within == settled


def test_max_contacts_ends_a_step():
    """A detaching step needs two touchdowns: with max_contacts = 1 it falls at the second."""
    tr = mp.trace(dataclasses.replace(P, max_contacts=1), DETACHING)
    assert tr["outcome"] == FALL and tr["events"][-1]["cause"] == "max_contacts"
    assert [e["kind"] for e in tr["events"]] == ["touchdown", "detach", "failure"]


def test_a_torque_grazing_its_limit_does_not_stall_the_step():
    """A design of the PSO's wider box whose hip torque grazes 2000 Nm in stance 2: each
    saturation mode's switch lay at the other's start, and the step toggled between them at
    1e-17 s per switch for ever (it hung a PSO run). The joint is now clipped without event
    location after GRAZE_REPEATS such switches; the step ends as the scipy reference's does."""
    params = dataclasses.replace(P, stiffness=(7111.542355427599, 4219.811182809181,
                                               25164.32606158837, 6834.47284908588))
    point = (1.1342105263157896, 3.0, 0.0, 1.4736842105263157)  # a node of the 20^4 grid
    tr = mp.trace(params, point)
    ref = Step(params)(*point)
    assert tr["outcome"] == ref.outcome == FALL
    assert tr["events"][-1]["cause"] == ref.cause == "liftoff_blocked"
    assert [e["kind"] for e in tr["events"]] == [
        "touchdown", "detach", "touchdown", "bottom", "liftoff", "failure"]
    assert tr["contacts"] == ref.contacts == 2
    assert mp.MAX_STEPS >= 10_000 and mp.FAILURE_CAUSES[14] == "stalled"


def test_flight2_foot_below_the_ground_is_a_fall():
    """The paper's optimum with the PD reading: the foot swings into the ground after liftoff
    (a crossing located in flight 2) or at the liftoff itself (the flight torques push it
    down at once)."""
    pts = np.load(DATA / "monoped_v3.npz")["points"]
    params = dataclasses.replace(P, stiffness=OPTIMUM, **V3_READING)
    d = mp.diagnostics(params, pts)
    for cause in (12, 13):
        i = np.flatnonzero(d["failure_cause"] == cause)[0]
        tr = mp.trace(params, pts[i])
        liftoff, fail = tr["events"][-2:]
        assert liftoff["kind"] == "liftoff" and fail["cause"] == mp.FAILURE_CAUSES[cause]
        foot = mp.foot_position(params, fail["z"])[1]
        if cause == 12:  # a located crossing of the ground, later in flight 2
            assert fail["t"] > liftoff["t"] and foot == pytest.approx(
                mp.foot_position(params, liftoff["z"])[1] - mp.FOOT_TOLERANCE, abs=1e-12)
        else:
            assert fail["t"] == liftoff["t"] and abs(foot) < 1e-9


READINGS = {"default": {}, "pd": {"flight_control": "pd"},
            "bilateral": {"contact": "bilateral_until_bottom"},
            "optimum_mu1": {"stiffness": OPTIMUM, "friction_mu": 1.0},
            "leg_length_rest": {"rest": "leg_length", "stiffness": (8000.0, 2000.0, 500.0, -300.0)}}


@pytest.mark.parametrize("reading", READINGS)
def test_kernel_against_an_independent_scipy_reference(reading):
    """tests/monoped_reference.py (solve_ivp DOP853 at 1e-12, KKT contact forces, events)
    against the kernel on grid points: outcomes, failure causes and touchdowns identical, next
    states within 1e-7, the diagnostics within their stated accuracy."""
    params = dataclasses.replace(P, **READINGS[reading])
    pool = _grid_sample(3000, 11)
    d_pool = mp.diagnostics(params, pool)
    pool_cause, pool_ok = d_pool["failure_cause"], d_pool["outcome"] == OK
    rng = np.random.default_rng(3)
    # 10 points that reach an apex, and 2 of every way to fail that the pool holds
    picks = [rng.choice(np.flatnonzero(pool_ok), min(10, pool_ok.sum()), replace=False)]
    picks += [rng.choice(np.flatnonzero(pool_cause == k), min(2, (pool_cause == k).sum()),
                         replace=False) for k in np.unique(pool_cause) if k > 0]
    pts = pool[np.concatenate(picks)]
    ns, c, d = mp.step_diagnostics(params, pts)
    ref = [Step(params)(*pt) for pt in pts]
    assert [r.outcome for r in ref] == list(c)
    assert [r.cause or "none" for r in ref] == [mp.FAILURE_CAUSES[int(x)]
                                               for x in d["failure_cause"]]
    ok = c == OK
    assert ok.sum() >= min(6, pool_ok.sum()) >= 1 and len(np.unique(d["failure_cause"])) >= 4
    assert [r.contacts for r in ref] == list(d["contacts"].astype(int))
    rns = np.array([r.next_state for r in ref])
    assert np.max(np.abs(ns[ok] - rns[ok])) < 1e-7
    for key, tol in (("touchdown_angle_error", 1e-8), ("apex_pose_error", 1e-7),
                     ("max_impulse_ratio", 1e-6), ("max_friction_ratio", 1e-3)):
        ours = d[key][ok]
        theirs = np.array([getattr(r, key) for r in ref])[ok]
        assert np.allclose(ours, theirs, rtol=tol, atol=tol), key


def test_check():
    assert mp.check(P) == []
    assert mp.check(dataclasses.replace(P, stiffness=(8000.0, 1.0, 1.0, 1.0))) == []  # PSD
    bad = mp.check(dataclasses.replace(P, stiffness=(8000.0, 1.0, 1.0, 2.0)))
    assert len(bad) == 1 and bad[0].startswith("model.stiffness:")
    assert mp.check(dataclasses.replace(P, stiffness=(0.0, 0.0, 0.0, 0.0)))[0].startswith(
        "model.stiffness:")
    for key, bad_value in (("knee", "sideways"), ("rest", "nope"), ("friction_mu", -1.0),
                           ("rest_length", 1.2), ("base_mass", 0.0), ("contact", "sticky"),
                           ("flight_control", "pid"), ("max_contacts", 0),
                           ("max_contacts", 2.5), ("friction_load", -0.1),
                           ("max_slide", 0.0)):
        problems = mp.check(dataclasses.replace(P, **{key: bad_value}))
        assert len(problems) == 1 and problems[0].startswith(f"model.{key}:"), key


def test_params_work_as_a_structured_config():
    cfg = OmegaConf.structured(mp.Params)
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist([
        "stiffness=[8100,5000,900,-500]", "friction_mu=0.8", "contact=bilateral_until_bottom",
        "flight_control=pd", "max_contacts=3"]))
    p = mp.Params(**OmegaConf.to_container(cfg))
    assert mp.check(p) == []
    assert mp.constants(p)[14:18] == (8100.0, 5000.0, 900.0, -500.0)
    assert mp.constants(p)[22:25] == (1.0, 0.0, 3.0)
    assert [a.name for a in mp.AXES] == ["y", "xdot", "alpha", "lambda"]
    assert [a.n for a in mp.AXES] == [20, 20, 20, 20]
    assert set(mp.SWITCHES) <= {f.name for f in dataclasses.fields(mp.Params)}
