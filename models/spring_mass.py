"""Apex-to-apex map of a point mass on a massless spring leg (the SLIP family).

State at apex: s = m g y / E with E = m g y + m xdot^2 / 2 (so y = E s / (m g),
xdot = sqrt(2 E (1 - s) / m)); action: angle of attack alpha from the vertical.

* Flight 1 (analytic): y(t) = y0 - g t^2 / 2 until the foot, held at alpha and length l_td,
  touches the ground: y = l_td cos(alpha), so t_td = sqrt(2 (y0 - l_td cos alpha) / g).
* Stance (numerical): with r = hip - foot, l = |r|, m r'' = F(l) r / l - m g e_y.
  Integrated by an adaptive Dormand-Prince 8(5,3) (DOP853) scheme. Liftoff l = l_td while
  extending is located exactly to the method's order by Hénon's trick: the last step is taken
  with the leg length as independent variable, dz/dl = f(z) / ldot, from the current l to
  l_td. The force is therefore never evaluated beyond l_td (where the knee law of NSLIP
  changes sign and becomes singular at l0).
* Flight 2 (analytic): apex height y' = y_lo + ydot_lo^2 / (2 g); s' = m g y' / E.

Leg laws (``law``): ``LINEAR`` F = k (l0 - l); ``KNEE`` (two segments l0/2 and a torsional
spring c at rest angle beta0) F = c (beta0 - beta) / ((l0/2) cos(beta/2)) with
l = l0 sin(beta/2).

Speed (the stages are a chain of dependent evaluations, so latency is what counts): the state
is a tuple of scalars (x, y, vx, vy, t, beta) and the tableau's zeros are skipped; the knee
angle beta is integrated with the state (dbeta/dt = 2 ldot / (l0 cos(beta/2))) instead of
calling asin in every stage; the first step comes from the law's time scale at touchdown and
Gustafsson's predictive control follows the shrinking steps of a knee leg nearing liftoff.

All jitted functions live in this module and call only each other, so numba's on-disk cache
(keyed by this file) cannot serve a stale kernel.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from models import dop853
from models.base import FALL, INFEASIBLE, MAX_STEP_TIME, OK, REVERSAL

VERSION = "2"  # bump whenever results change: part of every SLIP/NSLIP transition store's key

#: the paper's comparison of SLIP and NSLIP on their 800 x 800 grids (Fig. 4, Sec. III-C; Sec. IV-B)
PUBLISHED_PAIR = {"S_V_equal": True, "Q_V_ratio_nslip_over_slip": 1.36,
                  "S_R_equal_below_deg": 5.0}

LINEAR = 0
KNEE = 1

# DOP853 tableau (models.dop853): module-level tuples, frozen into the machine code
_NS, _USES, _OUT = dop853.N_STAGES, dop853.USES, dop853.OUT
_AN, _BN, _E3N, _E5N = dop853.A, dop853.B, dop853.E3, dop853.E5

_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_H0 = 1e-3  # time step [s] to restart with if the leg stops extending short of liftoff
_H_MIN = 1e-12


@njit(cache=True, nogil=True)
def _law_constants(law, p0, p1, p2, m, g):
    """P = (law, c0, c1, c2, g): the constants of _accel, folded once per batch."""
    if law == LINEAR:
        return (law, p0 / m, p1, 0.0, g)
    return (law, 2.0 * p0 / (m * p2), p1, 1.0 / p2, g)


@njit(cache=True, nogil=True, inline="always")
def _accel(P, x, y, vx, vy, beta):
    """(F / (m l), dbeta/dt) at hip (x, y), velocity (vx, vy), knee angle beta (KNEE only).

    The knee angle beta = 2 asin(l / l0) is integrated along (dbeta/dt = 2 ldot / (l0 cos(beta/2)))
    rather than evaluated: the libm asin would be most of a stage's latency."""
    law, c0, c1, c2, _ = P
    q = x * x + y * y
    leg = np.sqrt(q)
    if law == LINEAR:  # c0 = k / m, c1 = l0
        return c0 * (c1 / leg - 1.0), 0.0
    # KNEE: c0 = 2 c / (m l0), c1 = beta0, c2 = 1 / l0; r = 1 / (l cos(beta/2))
    r = 1.0 / (np.sqrt(1.0 - q * (c2 * c2)) * leg)
    return c0 * (c1 - beta) * r, 2.0 * c2 * (x * vx + y * vy) * r


@njit(cache=True, nogil=True, inline="always")
def _f(P, z, mode):
    """Stance field on z = (x, y, vx, vy, t, beta); mode 0: d/dt, mode 1: d/dl (Hénon)."""
    x, y, vx, vy = z[0], z[1], z[2], z[3]
    a, db = _accel(P, x, y, vx, vy, z[5])
    g = P[4]
    if mode == 0:
        return (vx, vy, a * x, a * y - g, 1.0, db)
    inv = np.sqrt(x * x + y * y) / (x * vx + y * vy)  # 1 / ldot
    return (vx * inv, vy * inv, a * x * inv, (a * y - g) * inv, inv, db * inv)


@njit(cache=True, nogil=True, inline="always")
def _comb(ks, cs):
    """sum_i cs[i] ks[i] on 6-tuples."""
    k, c = ks[0], cs[0]
    d = (c * k[0], c * k[1], c * k[2], c * k[3], c * k[4], c * k[5])
    for i in range(1, len(ks)):
        d = _axpy(d, cs[i], ks[i])
    return d


@njit(cache=True, nogil=True, inline="always")
def _axpy(z, c, k):
    """z + c k on 6-tuples."""
    return (z[0] + c * k[0], z[1] + c * k[1], z[2] + c * k[2], z[3] + c * k[3], z[4] + c * k[4],
            z[5] + c * k[5])


@njit(cache=True, nogil=True, inline="always")
def _at(z, h, ks, cs, k_new):
    """z + h (sum_i cs[i] ks[i] + cs[-1] k_new): the state a stage is evaluated at.

    k_new, the stage just computed, is added last and alone: the rest is summed meanwhile."""
    return _axpy(_axpy(z, h, _comb(ks, cs)), h * cs[len(ks)], k_new)


@njit(cache=True, nogil=True)
def _rk_step(P, z, k0, h, mode):
    """One DOP853 step of size h from z with k0 = f(z): (z_new, 5th- and 3rd-order error sums)."""
    k1 = _f(P, _axpy(z, h * _AN[1][0], k0), mode)
    k2 = _f(P, _at(z, h, (k0,), _AN[2], k1), mode)
    k3 = _f(P, _at(z, h, (k0,), _AN[3], k2), mode)
    k4 = _f(P, _at(z, h, (k0, k2), _AN[4], k3), mode)
    k5 = _f(P, _at(z, h, (k0, k3), _AN[5], k4), mode)
    k6 = _f(P, _at(z, h, (k0, k3, k4), _AN[6], k5), mode)
    k7 = _f(P, _at(z, h, (k0, k3, k4, k5), _AN[7], k6), mode)
    k8 = _f(P, _at(z, h, (k0, k3, k4, k5, k6), _AN[8], k7), mode)
    k9 = _f(P, _at(z, h, (k0, k3, k4, k5, k6, k7), _AN[9], k8), mode)
    k10 = _f(P, _at(z, h, (k0, k3, k4, k5, k6, k7, k8), _AN[10], k9), mode)
    k11 = _f(P, _at(z, h, (k0, k3, k4, k5, k6, k7, k8, k9), _AN[11], k10), mode)
    ks = (k0, k5, k6, k7, k8, k9, k10, k11)
    return _axpy(z, h, _comb(ks, _BN)), _comb(ks, _E5N), _comb(ks, _E3N)


@njit(cache=True, nogil=True)
def _error_norm(z, znew, d5, d3, h, rtol, atol):
    """Hairer's DOP853 error norm on (x, y, vx, vy) and the knee angle (time is exact).

    The knee angle (0 for LINEAR) adds to the sum of the 4 physical components' squares."""
    e5 = 0.0
    e3 = 0.0
    for j in (0, 1, 2, 3, 5):
        w = 1.0 / (atol + rtol * max(abs(z[j]), abs(znew[j])))
        e5 += (d5[j] * w) ** 2
        e3 += (d3[j] * w) ** 2
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * 4.0)


@njit(cache=True, nogil=True, inline="always")
def _root8(x):
    """x^(1/8) by three square roots (a fraction of the cost of pow)."""
    return np.sqrt(np.sqrt(np.sqrt(x)))


@njit(cache=True, nogil=True)
def _next_h(h, err, h_prev, err_prev):
    """Step after an accepted one (error err; the previous accepted: h_prev, err_prev or 0).

    Standard control h (0.9 / err)^(1/8), capped by Gustafsson's predictive controller
    h (h / h_prev) (0.9^8 err_prev / err^2)^(1/8), which follows a step size that keeps shrinking
    (a knee leg nearing liftoff) instead of being rejected every other step."""
    if err == 0.0:
        return h * _MAX_FACTOR
    fac = _SAFETY / _root8(err)
    if h_prev > 0.0:
        fac = min(fac, _SAFETY * (h / h_prev) * _root8(max(err_prev, 1e-2) / (err * err)))
    return h * min(_MAX_FACTOR, max(_MIN_FACTOR, fac))


@njit(cache=True, nogil=True)
def _hermite_root(a0, d0, a1, d1, h):
    """Fraction theta in (0, 1] where the cubic Hermite interpolant of a component crosses 0.

    a0 > 0 >= a1 (values), d0, d1 derivatives, h the step; bisection on the cubic."""
    lo, hi = 0.0, 1.0
    for _ in range(40):
        th = 0.5 * (lo + hi)
        h00 = (1.0 + 2.0 * th) * (1.0 - th) ** 2
        h10 = th * (1.0 - th) ** 2
        h01 = th * th * (3.0 - 2.0 * th)
        h11 = th * th * (th - 1.0)
        v = h00 * a0 + h10 * h * d0 + h01 * a1 + h11 * h * d1
        if v > 0.0:
            lo = th
        else:
            hi = th
    return hi


@njit(cache=True, nogil=True)
def _failure(z, znew, k0, k1, h):
    """Outcome of a step that ends with y <= 0 or vx < 0: whichever crossing came first."""
    ty = 2.0
    tv = 2.0
    if znew[1] <= 0.0:
        ty = _hermite_root(z[1], k0[1], znew[1], k1[1], h)
    if znew[2] < 0.0:
        tv = _hermite_root(z[2], k0[2], znew[2], k1[2], h)
    return FALL if ty <= tv else REVERSAL


@njit(cache=True, nogil=True)
def _first_step(law, p0, p2, m, l_td, ldot):
    """First stance step at tol 1e-10: a fraction of the law's time scale at touchdown.

    LINEAR: sqrt(m / k). KNEE: sqrt(m / k_eff), k_eff = 4 c / (l0^2 - l_td^2) the stiffness at
    rest, or the time the leg would take to reach the singular full extension l0, if shorter.
    The fractions are those that minimized the step attempts on random points."""
    if law == LINEAR:
        return 0.3 * np.sqrt(m / p0)
    return min(0.3 * np.sqrt(m * (p2 * p2 - l_td * l_td) / (4.0 * p0)),
               0.5 * (p2 - l_td) / abs(ldot))


@njit(cache=True, nogil=True)
def _stance(P, l_td, z, h, t_max, rtol, atol):
    """Integrate stance from touchdown state z to liftoff: (outcome code, liftoff state).

    z = (x, y, vx, vy, t, beta) relative to the foot, h the first step. Steps are in time (mode 0)
    until liftoff is within reach of the next step while the leg extends; then in leg length
    (mode 1, Hénon), the last step clipped to end exactly at l = l_td.
    """
    mode = 0
    h_prev = 0.0  # previous accepted step in the current mode (0: none), and its error
    err_prev = 0.0
    k0 = _f(P, z, mode)
    while True:
        if z[4] > t_max:
            return FALL, z
        leg = np.sqrt(z[0] * z[0] + z[1] * z[1])
        ldot = (z[0] * z[2] + z[1] * z[3]) / leg
        if mode == 0 and ldot > 0.0:
            # leg length after h, predicted with the leg acceleration from f(z) = k0
            lddot = (z[2] * z[2] + z[3] * z[3] + z[0] * k0[2] + z[1] * k0[3] - ldot * ldot) / leg
            if leg + h * ldot + 0.5 * h * h * max(lddot, 0.0) >= l_td:
                mode = 1
                h = h * ldot
                h_prev = 0.0
                k0 = _f(P, z, mode)
        elif mode == 1 and not ldot > 0.0:  # the leg stopped extending short of liftoff
            mode = 0
            h = _H0
            h_prev = 0.0
            k0 = _f(P, z, mode)
        last = False
        if mode == 1 and h >= l_td - leg:
            h = l_td - leg
            last = True
        znew, d5, d3 = _rk_step(P, z, k0, h, mode)
        if mode == 0 and not (znew[0] * znew[0] + znew[1] * znew[1] < l_td * l_td):
            # overshot liftoff (or left the law's domain: NaN): retry shorter, so that
            # liftoff is approached in leg length and the force never evaluated beyond it
            h *= 0.5
            if h < _H_MIN:
                return FALL, z
            continue
        err = _error_norm(z, znew, d5, d3, h, rtol, atol)
        if not (err <= 1.0):
            h *= _MIN_FACTOR if np.isnan(err) else max(_MIN_FACTOR, _SAFETY / _root8(err))
            if abs(h) < _H_MIN:
                return FALL, z
            continue
        k1 = _f(P, znew, mode)
        if znew[1] <= 0.0 or znew[2] < 0.0:
            return _failure(z, znew, k0, k1, h), z
        z = znew
        k0 = k1  # first stage of the next step
        if last:
            return OK, z
        h, h_prev, err_prev = _next_h(h, err, h_prev, err_prev), h, err


@njit(cache=True, nogil=True)
def _to_liftoff(law, p0, p2, P, beta, h_scale, l_td, m, g, energy, s, alpha, rtol, atol):
    """Flight 1 (analytic) and stance from apex (s, alpha): (code, liftoff state z)."""
    y0 = energy * s / (m * g)
    vx0 = np.sqrt(max(2.0 * energy * (1.0 - s) / m, 0.0))
    ca = np.cos(alpha)
    z = (np.nan, np.nan, np.nan, np.nan, np.nan, np.nan)
    if ca <= 0.0:  # the foot never reaches the ground before the body does
        return FALL, z
    drop = y0 - l_td * ca
    if drop < 0.0:  # foot under the ground at apex
        return INFEASIBLE, z
    t_td = np.sqrt(2.0 * drop / g)
    z = (-l_td * np.sin(alpha), l_td * ca, vx0, -g * t_td, t_td, beta)
    if z[0] * z[2] + z[1] * z[3] >= 0.0:
        # the leg does not compress at touchdown: it leaves the ground at once, descending
        return FALL, z
    h0 = _first_step(law, p0, p2, m, l_td, (z[0] * z[2] + z[1] * z[3]) / l_td) * h_scale
    return _stance(P, l_td, z, h0, MAX_STEP_TIME, rtol, atol)


@njit(cache=True, nogil=True)
def _flight_to_apex(z, g):
    """Outcome after liftoff state z, and the next apex height (NaN unless OK)."""
    vx, vy = z[2], z[3]
    if vy <= 0.0:  # no flight after liftoff
        return FALL, np.nan
    if vx < 0.0:
        return REVERSAL, np.nan
    if z[4] + vy / g > MAX_STEP_TIME:
        return FALL, np.nan
    if vx <= 0.0:  # xdot <= 0 at the next apex
        return REVERSAL, np.nan
    return OK, z[1] + vy * vy / (2.0 * g)


@njit(cache=True, nogil=True)
def _batch_constants(law, p0, p1, p2, l_td, m, g, rtol):
    P = _law_constants(law, p0, p1, p2, m, g)
    beta = 2.0 * np.arcsin(l_td / p2) if law == KNEE else 0.0  # knee angle at touchdown
    h_scale = _root8(rtol * 1e10)  # the first step's error ~ h^8
    return P, beta, h_scale


@njit(cache=True, nogil=True)
def apex_map(law, p0, p1, p2, l_td, m, g, energy, s, alpha, rtol, atol, next_s, code):
    """P(s_i, alpha_i) for every i: next normalized apex height and outcome code (in place)."""
    P, beta, h_scale = _batch_constants(law, p0, p1, p2, l_td, m, g, rtol)
    for i in range(s.size):
        c, z = _to_liftoff(law, p0, p2, P, beta, h_scale, l_td, m, g, energy, s[i], alpha[i],
                           rtol, atol)
        y_apex = np.nan
        if c == OK:
            c, y_apex = _flight_to_apex(z, g)
        code[i] = c
        next_s[i] = m * g * y_apex / energy


@njit(cache=True, nogil=True)
def liftoff_map(law, p0, p1, p2, l_td, m, g, energy, s, alpha, rtol, atol, state, code):
    """Liftoff state (x, y, vx, vy, t) relative to the foot, and the stance outcome (in place).

    The same path as :func:`apex_map` up to liftoff; for tests of the stance physics."""
    P, beta, h_scale = _batch_constants(law, p0, p1, p2, l_td, m, g, rtol)
    for i in range(s.size):
        c, z = _to_liftoff(law, p0, p2, P, beta, h_scale, l_td, m, g, energy, s[i], alpha[i],
                           rtol, atol)
        code[i] = c
        for j in range(5):
            state[i, j] = z[j] if c == OK else np.nan


def apex_height(energy: float, mass: float, gravity: float, s: np.ndarray) -> np.ndarray:
    """y = E s / (m g)."""
    return energy * np.asarray(s) / (mass * gravity)


def apex_speed(energy: float, mass: float, s: np.ndarray) -> np.ndarray:
    """xdot = sqrt(2 E (1 - s) / m)."""
    return np.sqrt(2.0 * energy * (1.0 - np.asarray(s)) / mass)


def normalized_height(energy: float, mass: float, gravity: float, y: np.ndarray) -> np.ndarray:
    """s = m g y / E."""
    return mass * gravity * np.asarray(y) / energy


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    return np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])


def run_batch(leg: LegSpec, points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Lift :func:`apex_map` to (N, 2) points (s, alpha [rad]): next s (N, 1), codes (N,)."""
    s, alpha = _columns(points)
    next_s = np.empty(s.size)
    code = np.empty(s.size, dtype=np.int8)
    apex_map(*leg, s, alpha, float(tol), float(tol), next_s, code)
    return next_s[:, None], code


def liftoff_batch(leg: LegSpec, points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Lift :func:`liftoff_map`: liftoff states (N, 5) = (x, y, vx, vy, t), stance codes (N,)."""
    s, alpha = _columns(points)
    state = np.empty((s.size, 5))
    code = np.empty(s.size, dtype=np.int8)
    liftoff_map(*leg, s, alpha, float(tol), float(tol), state, code)
    return state, code


class LegSpec(NamedTuple):
    """The kernel's model arguments: leg law, its three parameters, l_td, m, g, E."""

    law: int
    p0: float
    p1: float
    p2: float
    touchdown_length: float
    mass: float
    gravity: float
    energy: float
