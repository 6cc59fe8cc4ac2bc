"""The monoped kernel's continuous solution within a step and its event location: DOP853's
dense output against scipy's own, a located event on the true step against a root of
scipy's solution, and the location's other cases: the exact flow of computed-torque flight,
guards that read the contact force, guards crossed by g < 0, and roots at a step's ends
(models.monoped.kernel: ``_dense``, ``_locate``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import DOP853, solve_ivp
from scipy.optimize import brentq

from models import monoped as mp
from models.monoped import kernel as K
from models.monoped.params import constants

P = mp.Params(contact="unilateral", friction_mu=None)
C = constants(P)
H = mp.DT


def _stance(vx: float, vy: float, th: float = 0.3, tk: float = -1.0,
            phase: float = K.STANCE1, lam: float = 1.0) -> tuple:
    """A stance state (stance 1 unless ``phase`` says otherwise, thrust factor ``lam``) with
    the foot pinned and base velocity (vx, vy), and its mode."""
    J = mp.foot_jacobian(P, th, tk)[:, 2:]
    thd, tkd = np.linalg.solve(J, [-vx, -vy])
    z = (0.0, 0.8, th, tk, vx, vy, float(thd), float(tkd))
    r0, r1 = mp.inverse_kinematics(P, P.rest_length, 0.0)
    return z, K._enter(z, C, phase, lam, r0, r1, 0.0)


def _fun(U):
    return lambda t, y: np.array(K._deriv(tuple(y), C, U)[0])


GRID = [a.si_values() for a in mp.AXES]  # the grid's axes: y, xdot, alpha, lambda
#: a friction limit (G_FRICTION: the pinned foot slips, a failure), and the coulomb contact
#: (G_FRICTION: it starts to slide); the same dynamics as P while the foot sticks
CF = constants(mp.Params(contact="unilateral", friction_mu=0.5))
CC = constants(mp.Params(contact="coulomb", friction_mu=0.5))


def _flight(y0: float, xd0: float, alpha: float) -> tuple:
    """The apex state (y0, xd0) in the alpha = 0 pose and its flight-1 mode, the leg
    controlled to the angle of attack alpha (as ``_simulate`` starts a step)."""
    p0, p1 = mp.inverse_kinematics(P, P.rest_length, 0.0)
    r0, r1 = mp.inverse_kinematics(P, P.rest_length, alpha)
    z = (0.0, y0, p0, p1, xd0, 0.0, 0.0, 0.0)
    return z, K._enter(z, C, K.FLIGHT1, 1.0, r0, r1, 0.0)


def _crossing(z, U, i, c=C) -> tuple:
    """z stepped on by steps of size H until one crosses guard i (no guard crossed before,
    none other with it): that step, (z, k0, z1, k1, stages, g0, g1)."""
    k0, _, _, G0 = K._eval(z, c, U)
    assert not any(K._crossed(j, G0[j]) for j in range(K._NG))
    for _ in range(100):
        z1, stages = K._rk_stages(z, k0, H, c, U)
        k1, _, _, G1 = K._eval(z1, c, U)
        crossed = [j for j in range(K._NG) if K._crossed(j, G1[j])]
        if crossed:
            assert crossed == [i]
            return z, k0, z1, k1, stages, G0[i], G1[i]
        z, k0, G0 = z1, k1, G1
    raise AssertionError(f"guard {i} not crossed")


def _on_step(z, k0, U, i, c=C):
    """Guard i on the true step from z as a function of its size t (in exact flight the
    step is the flow)."""
    return lambda t: K._guard(K._rk(z, k0, t, c, U), c, U, i)


def _assert_on_the_true_step(z, k0, U, i, c, s, ze, h=H):
    """The contract of a location off exact flight: s in (0, h], the returned state on the
    crossed side and on the true step at s (up to the Euler correction's O(ds^2), here
    < 1e-12), the true step not crossed 2e-13 h earlier, and s the true step's root."""
    g = _on_step(z, k0, U, i, c)
    assert 0.0 < s <= h
    assert K._crossed(i, K._guard(ze, c, U, i))
    assert np.allclose(ze, K._rk(z, k0, s, c, U), rtol=0, atol=1e-12)
    assert not K._crossed(i, g(s - 2e-13 * h))
    assert abs(s - brentq(g, 0.0, h, xtol=1e-16, rtol=1e-15)) < 1e-12 * h


def test_dense_output_is_scipys_dop853_interpolant():
    z, U = _stance(1.2, -0.3)
    k0 = K._deriv(z, C, U)[0]
    z1, stages = K._rk_stages(z, k0, H, C, U)
    k1 = K._deriv(z1, C, U)[0]
    F = K._dense(z, z1, stages, k1, H, C, U)
    solver = DOP853(_fun(U), 0.0, np.array(z), H, first_step=H, rtol=1e6, atol=1e6)
    solver.step()
    assert solver.t == H  # the one step of size H, accepted
    assert np.allclose(z1, solver.y, rtol=0, atol=1e-13)
    theirs = solver.dense_output()
    for x in np.linspace(0.0, 1.0, 11):
        assert np.allclose(K._dense_at(z, F, x), theirs(x * H), rtol=0, atol=1e-13), x
    assert K._dense_at(z, F, 0.0) == z
    # 7th order: the interpolant is close to the true solution, not only to scipy's formula
    ref = solve_ivp(_fun(U), (0.0, H), np.array(z), method="DOP853", rtol=1e-13, atol=1e-13,
                    dense_output=True).sol
    err = max(np.max(np.abs(np.array(K._dense_at(z, F, x)) - ref(x * H)))
              for x in np.linspace(0.05, 0.95, 19))
    assert err < 1e-6


@pytest.mark.parametrize("vy, th, tk", [(-0.05, 0.3, -1.6), (-0.3, 0.5, -2.0)])
def test_a_located_event_is_on_the_true_step_at_the_root(vy, th, tk):
    """The bottom of stance 1 (G_PHASE = -ydot reaches 0): the located state is the true
    step's at s (not the interpolant's), the guard crossed there and not 1e-12 h earlier, and
    s is scipy's root of ydot to the integrator's accuracy."""
    z, U = _stance(1.0, vy, th, tk)  # a compressed leg: the base decelerates
    k0, _, _, G0 = K._eval(z, C, U)
    z1, stages = K._rk_stages(z, k0, H, C, U)
    k1, _, _, G1 = K._eval(z1, C, U)
    i = K.G_PHASE
    assert G0[i] > 0.0 and G1[i] <= 0.0  # the bottom lies inside this step
    s, ze = K._locate(z, k0, z1, k1, stages, H, G0[i], G1[i], C, U, i)
    assert 0.0 < s < H
    assert K._guard(ze, C, U, i) <= 0.0
    assert np.allclose(ze, K._rk(z, k0, s, C, U), rtol=0, atol=1e-13)
    assert K._guard(K._rk(z, k0, s - 2e-13 * H, C, U), C, U, i) > 0.0
    ref = solve_ivp(_fun(U), (0.0, H), np.array(z), method="DOP853", rtol=1e-13, atol=1e-13,
                    dense_output=True).sol
    assert abs(s - brentq(lambda t: ref(t)[5], 0.0, H, xtol=1e-16)) < 1e-9 * H


def test_a_torque_that_enters_saturation_does_not_leave_it_in_the_rounding():
    """At the entry into saturation the new mode's guard (s w - tau) is a few ulp of tau of
    either sign; probing the rounding right after the entry found 'exits' 4e-16 s later,
    and after three such the joint's torque was only clipped (its kink no longer located,
    the saturated time lost). The step's saturated time and end agree with half the step."""
    params = mp.Params(contact="unilateral", stiffness=(8100.0, 5000.0, 900.0, -500.0),
                       friction_mu=0.8)
    point = (1.4299287877176483, 2.690946918368334, 0.4511657087478311, 1.4976546651710874)
    full = mp.trace(params, point, max_events=100)
    half = mp.trace(params, point, dt=H / 2, max_events=100)
    assert full["outcome"] == half["outcome"]
    assert full["saturated_time"] > 3e-3
    assert abs(full["saturated_time"] - half["saturated_time"]) < 1e-8
    end, end_half = full["events"][-1], half["events"][-1]
    assert abs(end["t"] - end_half["t"]) < 1e-9
    assert np.max(np.abs(np.array(end["z"]) - np.array(end_half["z"]))) < 1e-8


@pytest.mark.parametrize("iy, ix, ia", [(3, 6, 6), (10, 15, 10), (19, 19, 3)])
def test_a_touchdown_in_computed_torque_flight_is_on_the_exact_flow(iy, ix, ia):
    """Flight 1 under computed-torque control (P's flight_control) from a grid apex: the
    touchdown (G_PHASE, foot height) is located on the closed-form flow, not on a step of the
    method. The returned state is the flow's at s bit for bit, crossed there and not 2e-13 h
    earlier, and s is the flow's root to 1e-13 h."""
    z, U = _flight(GRID[0][iy], GRID[1][ix], GRID[2][ia])
    assert K._exact_flight(C, U)
    i = K.G_PHASE
    z, k0, z1, k1, stages, g0, g1 = _crossing(z, U, i)
    assert z1 == K._flight_flow(z, H, C, U)  # the "step" is the flow itself
    s, ze = K._locate(z, k0, z1, k1, stages, H, g0, g1, C, U, i)
    assert 0.0 < s < H
    assert ze == K._flight_flow(z, s, C, U)
    assert K._guard(ze, C, U, i) <= 0.0
    g = lambda t: K._guard(K._flight_flow(z, t, C, U), C, U, i)  # noqa: E731
    assert g(s - 2e-13 * H) > 0.0
    assert abs(s - brentq(g, 0.0, H, xtol=1e-16, rtol=1e-15)) < 1e-13 * H


@pytest.mark.parametrize("z, U, i", [
    (*_stance(1.5, -0.3, 0.0, -1.4), K.G_AUX),  # stance 1: the unilateral contact's f_y -> 0
    (*_stance(1.5, 0.3, 0.2, -1.6, K.STANCE2), K.G_PHASE),  # stance 2's liftoff, f_y -> 0
    (*_stance(0.5, 0.3, -0.2, -1.8, K.STANCE2, 1.5), K.G_PHASE),  # the same with thrust
    # the Euler correction's first state not yet crossed (the force's rounding): it steps on
    (*_stance(1.0, -0.05, 0.2, -1.4), K.G_AUX),
    (*_stance(0.0, 1.0, 0.8, -1.6, K.STANCE2), K.G_PHASE),
], ids=["detach", "liftoff", "liftoff-thrust", "detach-euler", "liftoff-euler"])
def test_a_guard_that_reads_the_contact_force_is_located_on_the_true_step(z, U, i):
    """A guard that is the contact's normal force f_y (evaluated with the derivative, not
    from the state alone): the location's Newton rate is a difference of forces, and its
    Euler correction moves the state off the step. The located state is still on the true
    step at s (to 1e-12), on the crossed side there, not crossed 2e-13 h earlier on the true
    step, and s is the true step's root."""
    assert K._reads_force(i, C, U)
    z, k0, z1, k1, stages, g0, g1 = _crossing(z, U, i)
    s, ze = K._locate(z, k0, z1, k1, stages, H, g0, g1, C, U, i)
    assert s < H
    _assert_on_the_true_step(z, k0, U, i, C, s, ze)
    assert K._eval(ze, C, U)[1][1] <= 0.0  # the guard is the force: f_y has reached 0


@pytest.mark.parametrize("c, z, U, i", [
    (C, *_stance(0.5, -0.3, -0.4, -1.6), K.G_XDOT),  # the base stops: a reversal
    (CF, *_stance(1.5, -0.3, 0.4, -1.6), K.G_FRICTION),  # |f_x| reaches mu f_y: a slip
    (CC, *_stance(0.5, 0.3, 0.4, -1.6, K.STANCE2), K.G_FRICTION),  # coulomb: starts to slide
    # the Euler correction's first state not yet crossed (the force's rounding): it steps on
    (CF, *_stance(0.0, 0.05, 0.4, -1.6, K.STANCE2), K.G_FRICTION),
    (CC, *_stance(0.5, 1.0, 0.6, -1.4, K.STANCE2), K.G_FRICTION),
], ids=["reversal", "slip", "coulomb-slide", "slip-euler", "coulomb-slide-euler"])
def test_a_strict_guard_is_located_past_its_zero(c, z, U, i):
    """The guards crossed by g < 0 (G_XDOT, G_FRICTION), where g == 0 is not yet crossed:
    the located state has g < 0 strictly, the true step 2e-13 h earlier has g >= 0, and
    otherwise the contract of the true step as for the other guards."""
    assert not K._crossed(i, 0.0) and K._crossed(i, -1e-300)
    z, k0, z1, k1, stages, g0, g1 = _crossing(z, U, i, c)
    s, ze = K._locate(z, k0, z1, k1, stages, H, g0, g1, c, U, i)
    assert s < H
    _assert_on_the_true_step(z, k0, U, i, c, s, ze)
    assert K._guard(ze, c, U, i) < 0.0
    assert K._guard(K._rk(z, k0, s - 2e-13 * H, c, U), c, U, i) >= 0.0


def test_a_strict_guard_that_starts_at_zero_is_crossed_just_after():
    """G_XDOT = xdot starting at exactly 0 (not crossed: a reversal needs xdot < 0) and
    decreasing: the grid's xdot = 0 apex in computed-torque flight, the leg swinging forward,
    and a stance with the foot ahead at rest in x. The root is the step's start, and the
    location gives the first crossed state after it: s in (0, 1e-13 h], xdot < 0 there, on
    the flow (exactly) or on the true step."""
    assert not K._crossed(K.G_XDOT, 0.0) and K._crossed(K.G_PHASE, 0.0)
    i = K.G_XDOT
    assert GRID[1][0] == 0.0
    for z, U in (_flight(GRID[0][5], GRID[1][0], GRID[2][6]), _stance(0.0, -0.3, 0.8, -1.4)):
        k0, _, _, G0 = K._eval(z, C, U)
        z1, stages = K._rk_stages(z, k0, H, C, U)
        k1, _, _, G1 = K._eval(z1, C, U)
        assert G0[i] == 0.0 and k0[4] < 0.0 and G1[i] < 0.0
        s, ze = K._locate(z, k0, z1, k1, stages, H, G0[i], G1[i], C, U, i)
        assert 0.0 < s <= 1e-13 * H
        assert ze[4] < 0.0
        if K._exact_flight(C, U):
            assert ze == K._flight_flow(z, s, C, U)
        else:
            assert np.allclose(ze, K._rk(z, k0, s, C, U), rtol=0, atol=1e-12)


@pytest.mark.parametrize("z, U, i", [
    (*_flight(GRID[0][10], GRID[1][15], GRID[2][10]), K.G_PHASE),  # touchdown, exact flight
    (*_stance(1.0, -0.05, 0.3, -1.6), K.G_PHASE),  # the bottom
    (*_stance(1.5, 0.3, 0.2, -1.6, K.STANCE2), K.G_PHASE),  # liftoff (reads the force)
    (*_stance(0.5, -0.3, -0.4, -1.6), K.G_XDOT),  # a reversal (crossed by < 0)
], ids=["touchdown", "bottom", "liftoff", "reversal"])
def test_a_root_at_the_step_end_is_located_at_most_at_the_end(z, U, i):
    """Steps whose end lies at, or up to 1e-13 h past, the guard's root on the true step (the
    flow in exact flight), each crossed at its end: the location must not look past the step
    (s <= h) and must still return a crossed state, on the step at s, within 2e-13 h of its
    end."""
    z, k0, *_ = _crossing(z, U, i)
    g = _on_step(z, k0, U, i)
    r = brentq(g, 0.0, H, xtol=1e-16, rtol=1e-15)
    G0 = K._eval(z, C, U)[3]
    sizes = 0
    for m in range(0, 100, 7):
        h = r * (1.0 + m * 1e-15)  # the end within 1e-13 h past the root
        z1, stages = K._rk_stages(z, k0, h, C, U)
        k1, _, _, G1 = K._eval(z1, C, U)
        if not K._crossed(i, G1[i]):  # the end on the root's rounding, not crossed
            continue
        sizes += 1
        s, ze = K._locate(z, k0, z1, k1, stages, h, G0[i], G1[i], C, U, i)
        assert 0.0 < s <= h
        assert h - s <= 2e-13 * h
        assert K._crossed(i, K._guard(ze, C, U, i))
        if K._exact_flight(C, U):
            assert ze == K._flight_flow(z, s, C, U)
        else:
            assert np.allclose(ze, K._rk(z, k0, s, C, U), rtol=0, atol=1e-12)
    assert sizes >= 10
