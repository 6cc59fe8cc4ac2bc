"""Independent reference for the SLIP and NSLIP apex maps (paper Appendix).

Written from the paper's Appendix alone, not from the kernel: stance is integrated per point with
``scipy.integrate.solve_ivp`` (DOP853, rtol = atol = 1e-12) and terminal event functions
for liftoff, ground contact of the body and forward-velocity reversal; both flight phases
are analytic. Slow (milliseconds per point) and meant for tests only.

The model is chosen by its parameters: a params object with ``rest_angle_deg`` is NSLIP
(knee spring, written in the Appendix's arccos form), otherwise SLIP (linear spring).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from models.base import FALL, INFEASIBLE, MAX_STEP_TIME, OK, REVERSAL

RTOL = 1e-12
ATOL = 1e-12


@dataclass(frozen=True)
class Leg:
    """Touchdown/liftoff length, force along the leg F(l) (> 0 pushes) and potential V(l)."""

    l_td: float
    force: Callable[[float], float]
    potential: Callable[[float], float]


def leg(params) -> Leg:
    """The leg law of SLIP or NSLIP, from the Appendix's formulas."""
    l0, k = params.rest_length, params.stiffness
    if not hasattr(params, "rest_angle_deg"):  # SLIP: F = k (l0 - l)
        return Leg(l0, lambda l: k * (l0 - l), lambda l: 0.5 * k * (l0 - l) ** 2)
    beta0 = np.radians(params.rest_angle_deg)  # NSLIP: c = k is the knee stiffness

    def beta(l):
        return np.arccos(1.0 - 2.0 * l * l / l0**2)

    def force(l):
        b = beta(l)
        return 4.0 * l * k * (beta0 - b) / (l0**2 * np.sin(b))

    def potential(l):
        return 0.5 * k * (beta0 - beta(l)) ** 2

    return Leg(l0 * np.sin(0.5 * beta0), force, potential)


@dataclass
class Stance:
    """One step up to liftoff. ``outcome`` is OK if liftoff was reached, else final.

    States are (x, y, vx, vy) of the body relative to the foot (the foot is on the ground, so
    y is also the height). ``t`` (n,) and ``z`` (4, n) are the integrator's stance steps,
    touchdown first and liftoff (if reached) last.
    """

    outcome: int
    touchdown: np.ndarray | None = None
    t: np.ndarray | None = None
    z: np.ndarray | None = None

    @property
    def liftoff(self) -> np.ndarray:
        return self.z[:, -1]


def stance(params, s: float, alpha: float, reversal_event: bool = True, method: str = "DOP853",
           rtol: float = RTOL, atol: float = ATOL) -> Stance:
    """Flight to touchdown (analytic), then stance to liftoff (solve_ivp with events)."""
    m, g, energy = params.mass, params.gravity, params.energy
    lg = leg(params)
    y0 = energy * s / (m * g)
    vx0 = np.sqrt(2.0 * energy * (1.0 - s) / m)
    if np.cos(alpha) <= 0.0:  # the body reaches the ground before the foot does
        return Stance(FALL)
    if y0 < lg.l_td * np.cos(alpha):  # foot under the ground at apex
        return Stance(INFEASIBLE)
    t_td = np.sqrt(2.0 * (y0 - lg.l_td * np.cos(alpha)) / g)
    z_td = np.array([-lg.l_td * np.sin(alpha), lg.l_td * np.cos(alpha), vx0, -g * t_td])
    if z_td[0] * z_td[2] + z_td[1] * z_td[3] >= 0.0:  # the leg does not compress
        return Stance(FALL, z_td)

    def rhs(t, z):
        x, y, vx, vy = z
        l = np.hypot(x, y)
        a = lg.force(l) / (m * l)
        return [vx, vy, a * x, a * y - g]

    def liftoff(t, z):
        return np.hypot(z[0], z[1]) - lg.l_td

    def ground(t, z):
        return z[1]

    def reversal(t, z):
        return z[2]

    liftoff.terminal, liftoff.direction = True, 1
    ground.terminal, ground.direction = True, -1
    reversal.terminal, reversal.direction = True, -1
    events = [liftoff, ground] + ([reversal] if reversal_event else [])
    sol = solve_ivp(rhs, (t_td, MAX_STEP_TIME), z_td, method=method, rtol=rtol, atol=atol,
                    events=events)
    fired = [i for i, te in enumerate(sol.t_events) if te.size]
    if not fired:  # no liftoff within the time limit
        return Stance(FALL, z_td, sol.t, sol.y)
    first = min(fired, key=lambda i: sol.t_events[i][0])
    t = np.append(sol.t[:-1], sol.t_events[first][0])
    z = np.column_stack([sol.y[:, :-1], sol.y_events[first][0]])
    return Stance({0: OK, 1: FALL, 2: REVERSAL}[first], z_td, t, z)


def apex_after_liftoff(params, z_lo: np.ndarray) -> float:
    """Normalized height of the apex after liftoff state z_lo (ballistic flight)."""
    m, g = params.mass, params.gravity
    return m * g * (z_lo[1] + z_lo[3] ** 2 / (2.0 * g)) / params.energy


def reference_step(params, s: float, alpha: float, **solver) -> tuple[float, int]:
    """(next s, outcome) for one point; next s is NaN unless the outcome is OK.

    ``solver`` (method, rtol, atol) overrides the reference integrator, e.g. for a baseline."""
    st = stance(params, s, alpha, **solver)
    if st.outcome != OK:
        return np.nan, st.outcome
    t_lo = st.t[-1]
    _, _, vx, vy = st.liftoff
    if vy <= 0.0:  # no flight phase: no next apex
        return np.nan, FALL
    if t_lo + vy / params.gravity > MAX_STEP_TIME:
        return np.nan, FALL
    if vx <= 0.0:  # forward velocity <= 0 at liftoff, hence at the next apex
        return np.nan, REVERSAL
    return apex_after_liftoff(params, st.liftoff), OK


def reference_batch(params, points: np.ndarray, **solver) -> tuple[np.ndarray, np.ndarray]:
    """:func:`reference_step` over (N, 2) points: next s (N, 1) and outcomes (N,) int8."""
    res = [reference_step(params, float(s), float(a), **solver) for s, a in np.asarray(points)]
    next_s = np.array([r[0] for r in res], dtype=np.float64)[:, None]
    return next_s, np.array([r[1] for r in res], dtype=np.int8)


def total_energy(params, z: np.ndarray) -> np.ndarray:
    """Kinetic + gravitational + spring energy along stance states z (4, n)."""
    x, y, vx, vy = z
    m, g = params.mass, params.gravity
    return 0.5 * m * (vx**2 + vy**2) + m * g * y + leg(params).potential(np.hypot(x, y))
