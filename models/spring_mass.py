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

All jitted functions live in this module and call only each other, so numba's on-disk cache
(keyed by this file) cannot serve a stale kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.integrate._ivp import dop853_coefficients as _dop

from models.base import FALL, INFEASIBLE, MAX_STEP_TIME, OK, REVERSAL

LINEAR = 0
KNEE = 1

# DOP853 tableau (Hairer's coefficients, as tabulated by scipy); 12 stages, FSAL.
_NS = _dop.N_STAGES
_A = np.ascontiguousarray(_dop.A[:_NS, :_NS])
_B = np.ascontiguousarray(_dop.B)
_C = np.ascontiguousarray(_dop.C[:_NS])
_E3 = np.ascontiguousarray(_dop.E3[:_NS])
_E5 = np.ascontiguousarray(_dop.E5[:_NS])

_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_H0 = 1e-3  # first stance step [s]; the controller adapts from there
_H_MIN = 1e-12


@njit(cache=True, nogil=True, inline="always")
def leg_force(law: int, l: float, p0: float, p1: float, p2: float) -> float:
    """Spring force along the leg (positive = pushing the body away from the foot)."""
    if law == LINEAR:  # p0 = k, p1 = l0
        return p0 * (p1 - l)
    # KNEE: p0 = c, p1 = beta0 [rad], p2 = l0; beta = 2 asin(l / l0), cos(beta/2) = sqrt(1 - (l/l0)^2)
    u = l / p2
    return p0 * (p1 - 2.0 * np.arcsin(u)) / (0.5 * p2 * np.sqrt(1.0 - u * u))


@njit(cache=True, nogil=True, inline="always")
def _rhs(law, p0, p1, p2, m, g, z, mode, out):
    """Stance vector field; mode 0: d/dt of (x, y, vx, vy, t); mode 1: d/dl (Hénon)."""
    x, y, vx, vy = z[0], z[1], z[2], z[3]
    l = np.sqrt(x * x + y * y)
    a = leg_force(law, l, p0, p1, p2) / (m * l)
    if mode == 0:
        out[0] = vx
        out[1] = vy
        out[2] = a * x
        out[3] = a * y - g
        out[4] = 1.0
    else:
        inv = l / (x * vx + y * vy)  # 1 / ldot
        out[0] = vx * inv
        out[1] = vy * inv
        out[2] = a * x * inv
        out[3] = (a * y - g) * inv
        out[4] = inv


@njit(cache=True, nogil=True)
def _rk_step(law, p0, p1, p2, m, g, z, h, mode, K, ztmp, znew):
    """One DOP853 step of size h from z into znew; K[0] must hold f(z), K[1:] is filled."""
    for s in range(1, _NS):
        for j in range(5):
            acc = 0.0
            for r in range(s):
                acc += _A[s, r] * K[r, j]
            ztmp[j] = z[j] + h * acc
        _rhs(law, p0, p1, p2, m, g, ztmp, mode, K[s])
    for j in range(5):
        acc = 0.0
        for r in range(_NS):
            acc += _B[r] * K[r, j]
        znew[j] = z[j] + h * acc


@njit(cache=True, nogil=True)
def _error_norm(z, znew, K, h, rtol, atol):
    """Hairer's DOP853 error norm on the 4 physical components (time is exact)."""
    e5 = 0.0
    e3 = 0.0
    for j in range(4):
        sc = atol + rtol * max(abs(z[j]), abs(znew[j]))
        a5 = 0.0
        a3 = 0.0
        for r in range(_NS):
            a5 += _E5[r] * K[r, j]
            a3 += _E3[r] * K[r, j]
        e5 += (a5 / sc) ** 2
        e3 += (a3 / sc) ** 2
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * 4.0)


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
def _failure(z, znew, K, h):
    """Outcome of a step that ends with y <= 0 or vx < 0: whichever crossing came first."""
    ty = 2.0
    tv = 2.0
    if znew[1] <= 0.0:
        ty = _hermite_root(z[1], K[0, 1], znew[1], K[_NS, 1], h)
    if znew[2] < 0.0:
        tv = _hermite_root(z[2], K[0, 2], znew[2], K[_NS, 2], h)
    return FALL if ty <= tv else REVERSAL


@njit(cache=True, nogil=True)
def _stance(law, p0, p1, p2, m, g, l_td, z, t_max, rtol, atol, K, ztmp, znew):
    """Integrate stance from touchdown state z (in place) to liftoff; returns outcome code.

    z = (x, y, vx, vy, t) relative to the foot; on OK, z holds the liftoff state. Steps are
    in time (mode 0) until liftoff is within reach of the next step while the leg extends;
    then in leg length (mode 1, Hénon), the last step clipped to end exactly at l = l_td.
    """
    mode = 0
    h = _H0
    _rhs(law, p0, p1, p2, m, g, z, mode, K[0])
    while True:
        if z[4] > t_max:
            return FALL
        l = np.sqrt(z[0] * z[0] + z[1] * z[1])
        ldot = (z[0] * z[2] + z[1] * z[3]) / l
        if mode == 0 and ldot > 0.0:
            # leg length after h, predicted with the leg acceleration from f(z) = K[0]
            lddot = (z[2] * z[2] + z[3] * z[3] + z[0] * K[0, 2] + z[1] * K[0, 3] - ldot * ldot) / l
            if l + h * ldot + 0.5 * h * h * max(lddot, 0.0) >= l_td:
                mode = 1
                h = h * ldot
                _rhs(law, p0, p1, p2, m, g, z, mode, K[0])
        elif mode == 1 and not ldot > 0.0:  # the leg stopped extending short of liftoff
            mode = 0
            h = _H0
            _rhs(law, p0, p1, p2, m, g, z, mode, K[0])
        last = False
        if mode == 1 and h >= l_td - l:
            h = l_td - l
            last = True
        _rk_step(law, p0, p1, p2, m, g, z, h, mode, K, ztmp, znew)
        if mode == 0 and not (np.sqrt(znew[0] * znew[0] + znew[1] * znew[1]) < l_td):
            # overshot liftoff (or left the law's domain: NaN): retry shorter, so that
            # liftoff is approached in leg length and the force never evaluated beyond it
            h *= 0.5
            if h < _H_MIN:
                return FALL
            continue
        err = _error_norm(z, znew, K, h, rtol, atol)
        if not (err <= 1.0):
            h *= _MIN_FACTOR if err != err else max(_MIN_FACTOR, _SAFETY * err ** (-1.0 / 8.0))
            if abs(h) < _H_MIN:
                return FALL
            continue
        _rhs(law, p0, p1, p2, m, g, znew, mode, K[_NS])
        if znew[1] <= 0.0 or znew[2] < 0.0:
            return _failure(z, znew, K, h)
        for j in range(5):
            z[j] = znew[j]
            K[0, j] = K[_NS, j]  # first stage of the next step
        if last:
            return OK
        h *= _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, max(_MIN_FACTOR, _SAFETY * err ** (-1.0 / 8.0)))


@njit(cache=True, nogil=True)
def apex_map(law, p0, p1, p2, l_td, m, g, energy, s, alpha, rtol, atol, next_s, code):
    """P(s_i, alpha_i) for every i: next normalized apex height and outcome code (in place)."""
    K = np.empty((_NS + 1, 5))  # stages, then f at the step's end
    ztmp = np.empty(5)
    znew = np.empty(5)
    z = np.empty(5)
    for i in range(s.size):
        next_s[i] = np.nan
        y0 = energy * s[i] / (m * g)
        vx0 = np.sqrt(max(2.0 * energy * (1.0 - s[i]) / m, 0.0))
        ca = np.cos(alpha[i])
        if ca <= 0.0:  # the foot never reaches the ground before the body does
            code[i] = FALL
            continue
        drop = y0 - l_td * ca
        if drop < 0.0:  # foot under the ground at apex
            code[i] = INFEASIBLE
            continue
        t_td = np.sqrt(2.0 * drop / g)
        z[0] = -l_td * np.sin(alpha[i])
        z[1] = l_td * ca
        z[2] = vx0
        z[3] = -g * t_td
        z[4] = t_td
        if z[0] * z[2] + z[1] * z[3] >= 0.0:
            # the leg does not compress at touchdown: it leaves the ground at once, descending
            code[i] = FALL
            continue
        c = _stance(law, p0, p1, p2, m, g, l_td, z, MAX_STEP_TIME, rtol, atol, K, ztmp, znew)
        if c != OK:
            code[i] = c
            continue
        vx, vy = z[2], z[3]
        if vy <= 0.0:  # no flight after liftoff
            code[i] = FALL
            continue
        if vx < 0.0:
            code[i] = REVERSAL
            continue
        if z[4] + vy / g > MAX_STEP_TIME:
            code[i] = FALL
            continue
        if vx <= 0.0:  # xdot <= 0 at the next apex
            code[i] = REVERSAL
            continue
        code[i] = OK
        next_s[i] = m * g * (z[1] + vy * vy / (2.0 * g)) / energy


def apex_height(energy: float, mass: float, gravity: float, s: np.ndarray) -> np.ndarray:
    """y = E s / (m g)."""
    return energy * np.asarray(s) / (mass * gravity)


def apex_speed(energy: float, mass: float, s: np.ndarray) -> np.ndarray:
    """xdot = sqrt(2 E (1 - s) / m)."""
    return np.sqrt(2.0 * energy * (1.0 - np.asarray(s)) / mass)


def normalized_height(energy: float, mass: float, gravity: float, y: np.ndarray) -> np.ndarray:
    """s = m g y / E."""
    return mass * gravity * np.asarray(y) / energy


def run_batch(
    law: int,
    force_params: tuple[float, float, float],
    touchdown_length: float,
    mass: float,
    gravity: float,
    energy: float,
    points: np.ndarray,
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Lift :func:`apex_map` to an (N, 2) array of (s, alpha [rad]) points."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    s = np.ascontiguousarray(pts[:, 0])
    alpha = np.ascontiguousarray(pts[:, 1])
    next_s = np.empty(s.size)
    code = np.empty(s.size, dtype=np.int8)
    p0, p1, p2 = (float(v) for v in force_params)
    apex_map(law, p0, p1, p2, float(touchdown_length), float(mass), float(gravity),
             float(energy), s, alpha, float(tol), float(tol), next_s, code)
    return next_s[:, None], code
