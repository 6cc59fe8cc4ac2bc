"""The planar monoped (SPEC §9): mechanics, impact, kinematics, convergence, outcomes.

Energy and momentum checks run the model's own integrator (``monoped.integrate``: one phase,
fixed steps, no events) with the controller switched off through the parameters.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from models import monoped as mp
from models.base import DEG, FALL, INFEASIBLE, OK, REVERSAL

P = mp.Params()
PASSIVE = dataclasses.replace(P, hip_kp=0.0, hip_kd=0.0, knee_kp=0.0, knee_kd=0.0,
                              stiffness=(0.0, 0.0, 0.0, 0.0))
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
    """Next states at DT and 2 DT vs a reference at DT / 16 (SPEC §9: median <= 1e-8,
    max <= 1e-5), the outcomes identical, and the error falling at the method's order."""
    pts = _grid_sample(150, 7)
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


@pytest.mark.parametrize(("point", "outcome"), [
    ((0.85, 1.0, 10.0, 1.5), INFEASIBLE),  # y <= l0: the foot would start in the ground
    ((0.70, 1.0, 10.0, 1.5), INFEASIBLE),
    ((1.00, 0.0, 45.0, 1.0), REVERSAL),  # standing still, the leg swings forward: pushed back
    ((0.9447, 2.0526, 2.3684, 1.5), FALL),  # fast and low, steep leg: the knee hits the ground
    ((0.9921, 1.5789, 4.7368, 1.5), mp.KNEE_FLIP),
])
def test_hand_picked_outcomes(point, outcome):
    y, xd, alpha, lam = point
    ns, c = mp.step(P, np.array([[y, xd, alpha * DEG, lam]]))
    assert c[0] == outcome
    assert np.all(np.isnan(ns[0]))


def test_a_bounce_in_place_and_the_batch_interface():
    pts = np.array([[1.0, 1.0, 10 * DEG, 1.2], [1.2, 2.0, 20 * DEG, 1.5], [0.8, 1.0, 0.0, 1.0]])
    ns, c = mp.step(P, pts)
    assert ns.shape == (3, 2) and ns.dtype == np.float64 and c.dtype == np.int8
    assert list(c) == [OK, OK, INFEASIBLE]
    assert np.all(np.isfinite(ns[:2])) and np.all(ns[:2, 1] > 0)
    d = mp.diagnostics(P, pts)
    assert np.array_equal(d["outcome"], c)
    assert np.all(np.abs(d["touchdown_angle_error"][:2]) < 10 * DEG)
    assert np.all(d["max_friction_ratio"][:2] > 0) and np.isnan(d["max_friction_ratio"][2])
    empty_ns, empty_c = mp.step(P, np.empty((0, 4)))
    assert empty_ns.shape == (0, 2) and empty_c.shape == (0,)
    # a single point gives the same answer alone as in a batch
    ns1, c1 = mp.step(P, pts[1:2])
    assert np.array_equal(ns1, ns[1:2]) and c1[0] == c[1]


def test_switches_run_and_matter():
    pts = _grid_sample(40, 3)
    base = mp.step(P, pts)[1]
    for change in ({"knee": "backward"}, {"rest": "leg_length"},
                   {"stiffness": (8000.0, 2000.0, 500.0, -300.0)}):
        c = mp.step(dataclasses.replace(P, **change), pts)[1]
        assert set(np.unique(c)) <= {0, 1, 2, 3, 4}
    slippery = mp.step(dataclasses.replace(P, friction_mu=0.05), pts)[1]
    assert (slippery == OK).sum() < (base == OK).sum()
    assert np.all(slippery[base != OK] != OK)


def test_check():
    assert mp.check(P) == []
    assert mp.check(dataclasses.replace(P, stiffness=(8000.0, 1.0, 1.0, 1.0))) == []  # PSD
    bad = mp.check(dataclasses.replace(P, stiffness=(8000.0, 1.0, 1.0, 2.0)))
    assert len(bad) == 1 and bad[0].startswith("model.stiffness:")
    assert mp.check(dataclasses.replace(P, stiffness=(0.0, 0.0, 0.0, 0.0)))[0].startswith(
        "model.stiffness:")
    assert mp.check(dataclasses.replace(P, knee="sideways"))[0].startswith("model.knee:")
    assert mp.check(dataclasses.replace(P, rest="nope"))[0].startswith("model.rest:")
    assert mp.check(dataclasses.replace(P, friction_mu=-1.0))[0].startswith(
        "model.friction_mu:")
    assert mp.check(dataclasses.replace(P, rest_length=1.2))[0].startswith("model.rest_length:")
    assert mp.check(dataclasses.replace(P, base_mass=0.0))[0].startswith("model.base_mass:")


def test_params_work_as_a_structured_config():
    cfg = OmegaConf.structured(mp.Params)
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(["stiffness=[8100,5000,900,-500]",
                                                       "friction_mu=0.8"]))
    p = mp.Params(**OmegaConf.to_container(cfg))
    assert mp.check(p) == []
    assert mp.constants(p)[14:18] == (8100.0, 5000.0, 900.0, -500.0)
    assert [a.name for a in mp.AXES] == ["y", "xdot", "alpha", "lambda"]
    assert [a.n for a in mp.AXES] == [20, 20, 20, 20]
