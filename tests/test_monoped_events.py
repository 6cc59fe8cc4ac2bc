"""The monoped kernel's continuous solution within a step and its event location: DOP853's
dense output against scipy's own, and a located event on the true step against a root of
scipy's solution (models.monoped.kernel: ``_dense``, ``_locate``)."""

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


def _stance(vx: float, vy: float, th: float = 0.3, tk: float = -1.0) -> tuple:
    """A stance-1 state with the foot pinned and base velocity (vx, vy), and its mode."""
    J = mp.foot_jacobian(P, th, tk)[:, 2:]
    thd, tkd = np.linalg.solve(J, [-vx, -vy])
    z = (0.0, 0.8, th, tk, vx, vy, float(thd), float(tkd))
    r0, r1 = mp.inverse_kinematics(P, P.rest_length, 0.0)
    return z, K._enter(z, C, K.STANCE1, 1.0, r0, r1, 0.0)


def _fun(U):
    return lambda t, y: np.array(K._deriv(tuple(y), C, U)[0])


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
