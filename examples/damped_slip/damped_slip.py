"""Damped SLIP with a thrust: a point mass on a massless prismatic leg with a linear spring, a
linear damper and a spring that the thrust action stiffens at the bottom of stance.

A model of one's own for the viability-sweeps pipeline (see docs/own-model.md): this module
and the configs beside it (``model/damped_slip.yaml``, ``robust/damped_slip.yaml``,
``operating_point/damped_slip.yaml``), nothing in the repository.

State at apex: apex height y [m] and forward speed xdot [m/s] (2-D: the total energy
E = m g y + m xdot^2 / 2 is not constant). Actions: the angle of attack alpha [rad] from the
vertical, the foot placed ahead of the hip at leg length l0, and the thrust factor lambda [1].

* Flight 1 (analytic): y(t) = y0 - g t^2 / 2 until y = l0 cos(alpha), t_td = sqrt(2 (y0 - l0 cos
  alpha) / g); the hip is then at (x, y) = (-l0 sin alpha, l0 cos alpha) from the foot.
* Stance (numerical): with r = hip - foot, l = |r|, ldot = r . rdot / l, the force along the
  leg is F = -kappa (l - l0) - c ldot and m r'' = F r / l - m g e_y, where the stiffness is
  kappa = k until the bottom, the first instant at which ldot = 0 (the leg at its shortest,
  l_b), and kappa = lambda k from then on (the thrust law: the spring is stiffened, or
  preloaded, by the factor lambda as the leg starts to extend). The switch puts the energy
  dE = (lambda - 1) k (l0 - l_b)^2 / 2 into the spring at once (lambda = 1: none, lambda < 1
  takes energy out). The ground can only push, so liftoff is where F falls to 0 (l < l0 when
  c > 0; l = l0 when c = 0, as SLIP); the massless leg then springs back to l0 at once. The
  energy balance of a step is therefore
      E' = E + (lambda - 1) k (l0 - l_b)^2 / 2 - c int ldot^2 dt - lambda k (l0 - l_lo)^2 / 2,
  exactly E' = E + (lambda - 1) k (l0 - l_b)^2 / 2 when c = 0, and with c = 0 and lambda = 1
  the model is the SLIP. Integrated by fixed-step classical RK4 with step
  h = 0.005 min(sqrt(m / k), m / c) (tol / 1e-10)^(1/4) up to the bottom and h / sqrt(lambda)
  after it (for lambda > 1: the stiffer spring's time scale); the bottom, liftoff, ground
  contact (y = 0) and reversal (xdot = 0) are located inside a step by the Illinois method on
  the fraction theta of an RK4 step of theta h from the step's start. With lambda = 1 the
  bottom is not located (nothing switches there), so those steps are version 1's exactly.
* Flight 2 (analytic): y' = y_lo + ydot_lo^2 / (2 g), xdot' = xdot_lo.

Outcomes, as the built-in SLIP's (:mod:`models.spring_mass`): infeasible if y0 < l0 cos alpha;
fall if cos alpha <= 0, if the leg does not compress at touchdown, if y reaches 0 in stance or
if the step takes longer than MAX_STEP_TIME; reversal if xdot < 0 in stance or xdot' <= 0;
plus the model's own ``NO_FLIGHT`` (4): the leg force vanished while the body was still
descending (ydot_lo <= 0), so there is no flight phase (the built-in SLIP counts it a fall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from models.base import (
    DEG,
    FALL,
    INFEASIBLE,
    MAX_STEP_TIME,
    OK,
    OUTCOME_NAMES,
    REVERSAL,
    Axis,
    Model,
)

NAME = "damped_slip"
VERSION = "2"  # bump whenever results change: part of every transition store's key
NO_FLIGHT = 4  #: the model's own outcome code: ydot <= 0 at liftoff, no flight phase

AXES = (
    Axis("y", "state", "m", 0.8, 2.0, 20, 1.0, "m", bounds=(0.0, 10.0)),
    Axis("xdot", "state", "m/s", 2.0, 8.0, 20, 1.0, "m/s", bounds=(0.0, 50.0)),
    Axis("alpha", "action", "deg", 20.0, 45.0, 20, DEG, "rad", bounds=(-89.0, 89.0)),
    Axis("lambda", "action", "1", 1.0, 2.0, 20, 1.0, "1", bounds=(0.1, 10.0)),
)

_STEP_FRACTION = 0.005  # RK4 step at tol 1e-10, in units of the shortest time scale
_ROOT_ITERATIONS = 100
_BOTTOM = -1  # not an outcome: the event at which stance switches to the thrust stiffness


@dataclass(frozen=True)
class Params:
    """Damped SLIP parameters (the SLIP of conf/model/slip.yaml plus a leg damper)."""

    mass: float = 80.0  # m, kg
    stiffness: float = 8200.0  # k, N/m (lambda k after the bottom of stance)
    damping: float = 100.0  # c, N s/m (critical damping 2 sqrt(k m) = 1620 N s/m)
    rest_length: float = 1.0  # l0, m
    gravity: float = 9.81  # g, m/s^2


def check(params: Params) -> list[str]:
    """Reasons these parameters cannot work, as 'model.<key>: reason'."""
    problems = [f"model.{k}: must be finite and > 0 (got {v})" for k, v in vars(params).items()
                if k != "damping" and not 0 < v < math.inf]
    if not 0 <= params.damping < math.inf:
        problems.append(f"model.damping: must be finite and >= 0 (got {params.damping})")
    return problems


def step_size(params: Params, tol: float) -> float:
    """h = 0.005 min(sqrt(m / k), m / c) (tol / 1e-10)^(1/4) [s]: RK4's global error ~ h^4
    (the kernel takes h / sqrt(lambda) after the bottom when lambda > 1)."""
    scale = math.sqrt(params.mass / params.stiffness)
    if params.damping > 0:
        scale = min(scale, params.mass / params.damping)
    return _STEP_FRACTION * scale * (tol / 1e-10) ** 0.25


@njit(cache=True, nogil=True, inline="always")
def _field(km, cm, l0, g, x, y, vx, vy):
    """d/dt (x, y, vx, vy) in stance: (vx, vy, F x / (m l), F y / (m l) - g)."""
    leg = math.sqrt(x * x + y * y)
    ldot = (x * vx + y * vy) / leg
    a = (km * (l0 - leg) - cm * ldot) / leg  # F / (m l)
    return vx, vy, a * x, a * y - g


@njit(cache=True, nogil=True)
def _rk4(km, cm, l0, g, z, h):
    """One classical RK4 step of size h from z = (x, y, vx, vy)."""
    k1 = _field(km, cm, l0, g, z[0], z[1], z[2], z[3])
    k2 = _field(km, cm, l0, g, z[0] + 0.5 * h * k1[0], z[1] + 0.5 * h * k1[1],
                z[2] + 0.5 * h * k1[2], z[3] + 0.5 * h * k1[3])
    k3 = _field(km, cm, l0, g, z[0] + 0.5 * h * k2[0], z[1] + 0.5 * h * k2[1],
                z[2] + 0.5 * h * k2[2], z[3] + 0.5 * h * k2[3])
    k4 = _field(km, cm, l0, g, z[0] + h * k3[0], z[1] + h * k3[1], z[2] + h * k3[2],
                z[3] + h * k3[3])
    w = h / 6.0
    return (z[0] + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            z[1] + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            z[2] + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            z[3] + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]))


@njit(cache=True, nogil=True, inline="always")
def _event(km, cm, l0, z, which):
    """Event functions, > 0 before the event: 0: F / m = kappa (l0 - l) / m - c ldot / m (km =
    kappa / m), 1: y, 2: xdot, 3: -r . rdot = -l ldot (the bottom: the leg stops shortening)."""
    if which == 0:
        leg = math.sqrt(z[0] * z[0] + z[1] * z[1])
        return km * (l0 - leg) - cm * (z[0] * z[2] + z[1] * z[3]) / leg
    if which == 3:
        return -(z[0] * z[2] + z[1] * z[3])
    return z[1] if which == 1 else z[2]


@njit(cache=True, nogil=True)
def _crossing(km, cm, l0, g, z, h, which):
    """theta in (0, 1] where event ``which`` of RK4(z, theta h) reaches 0 (Illinois method)."""
    lo, hi = 0.0, 1.0
    f_lo = _event(km, cm, l0, z, which)
    f_hi = _event(km, cm, l0, _rk4(km, cm, l0, g, z, h), which)
    side = 0
    for _ in range(_ROOT_ITERATIONS):
        if f_hi == f_lo or hi - lo <= 1e-15:
            break
        th = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < th < hi:
            th = 0.5 * (lo + hi)
        f = _event(km, cm, l0, _rk4(km, cm, l0, g, z, th * h), which)
        if f == 0.0:
            return th
        if f > 0.0:
            lo, f_lo = th, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = th, f
            if side == 1:
                f_lo *= 0.5
            side = 1
    return hi


@njit(cache=True, nogil=True)
def _stance(km, cm, l0, g, z, t, h, km_thrust, h_thrust):
    """Touchdown state z at time t to liftoff: (code, liftoff z, liftoff time). The stiffness
    is k / m = km until the bottom, km_thrust after it (and the RK4 step h_thrust); with
    km_thrust == km (lambda = 1) the bottom is not located at all."""
    bottomed = km_thrust == km
    while True:
        if t > MAX_STEP_TIME:
            return FALL, z, t
        znew = _rk4(km, cm, l0, g, z, h)
        bottom = not bottomed and not _event(km, cm, l0, znew, 3) > 0.0
        lift = _event(km, cm, l0, z, 0) > 0.0 and not _event(km, cm, l0, znew, 0) > 0.0
        ground = not znew[1] > 0.0
        back = znew[2] < 0.0
        if bottom or lift or ground or back:  # the first of the events in this step wins
            best, code = 2.0, OK
            for which, fired, outcome in ((3, bottom, _BOTTOM), (0, lift, OK),
                                          (1, ground, FALL), (2, back, REVERSAL)):
                if fired:
                    th = _crossing(km, cm, l0, g, z, h, which)
                    if th < best:
                        best, code = th, outcome
            z = _rk4(km, cm, l0, g, z, best * h)
            t += best * h
            if code != _BOTTOM:
                return code, z, t
            bottomed, km, h = True, km_thrust, h_thrust  # the bottom: lambda from here on
            continue
        z = znew
        t += h


@njit(cache=True, nogil=True)
def apex_map(m: float, k: float, c: float, l0: float, g: float, h: float, y0: np.ndarray,
             vx0: np.ndarray, alpha: np.ndarray, lam: np.ndarray, next_y: np.ndarray,
             next_vx: np.ndarray, code: np.ndarray) -> None:
    """P((y0_i, vx0_i), (alpha_i, lam_i)) for every i: next apex height, speed and outcome (in
    place)."""
    km, cm = k / m, c / m
    for i in range(y0.size):
        next_y[i] = np.nan
        next_vx[i] = np.nan
        ca = math.cos(alpha[i])
        if ca <= 0.0:  # the foot never reaches the ground before the body does
            code[i] = FALL
            continue
        drop = y0[i] - l0 * ca
        if drop < 0.0:  # foot under the ground at apex
            code[i] = INFEASIBLE
            continue
        t_td = math.sqrt(2.0 * drop / g)
        z = (-l0 * math.sin(alpha[i]), l0 * ca, vx0[i], -g * t_td)
        if z[0] * z[2] + z[1] * z[3] >= 0.0:  # the leg does not compress: no stance
            code[i] = FALL
            continue
        c_i, z, t = _stance(km, cm, l0, g, z, t_td, h, lam[i] * km,
                            h / math.sqrt(max(lam[i], 1.0)))
        if c_i == OK:
            if not z[3] > 0.0:
                c_i = NO_FLIGHT
            elif z[2] <= 0.0:
                c_i = REVERSAL
            elif t + z[3] / g > MAX_STEP_TIME:
                c_i = FALL
        code[i] = c_i
        if c_i == OK:
            next_y[i] = z[1] + z[3] * z[3] / (2.0 * g)
            next_vx[i] = z[2]


def step(params: Params, points: np.ndarray, tol: float = 1e-10
         ) -> tuple[np.ndarray, np.ndarray]:
    """(y [m], xdot [m/s], alpha [rad], lambda [1]) points (N, 4) -> next (y, xdot) (N, 2),
    codes (N,)."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 4)
    n = pts.shape[0]
    next_y, next_vx = np.empty(n), np.empty(n)
    code = np.empty(n, dtype=np.int8)
    apex_map(float(params.mass), float(params.stiffness), float(params.damping),
             float(params.rest_length), float(params.gravity), step_size(params, float(tol)),
             *(np.ascontiguousarray(pts[:, j]) for j in range(4)), next_y, next_vx, code)
    return np.stack([next_y, next_vx], axis=1), code


def energy(params: Params, state: np.ndarray) -> np.ndarray:
    """E = m g y + m xdot^2 / 2 [J] of apex states (..., 2) = (y, xdot)."""
    state = np.asarray(state, dtype=np.float64)
    return params.mass * (params.gravity * state[..., 0] + 0.5 * state[..., 1] ** 2)


MODEL = Model(NAME, VERSION, Params, AXES, step, check, "fig:damped_slipT",
              outcome_names={**OUTCOME_NAMES, NO_FLIGHT: "no_flight"}, color="tab:green",
              step_ends_at="the next apex")
