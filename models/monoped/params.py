"""The monoped's parameters: the paper's values, the modelling switches, their checks, and
how they are packed for the kernel (:class:`models.monoped.kernel.Constants`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from models.base import DEG, Axis
from models.monoped.kernel import Constants

NAME = "monoped"

TRANSITION_FIGURE = "fig:monokernel"

AXES = (
    Axis("y", "state", "m", 0.85, 1.75, 20, 1.0, "m", long_name="apex height"),
    Axis("xdot", "state", "m/s", 0.0, 3.0, 20, 1.0, "m/s", long_name="forward speed at apex"),
    Axis("alpha", "action", "deg", 0.0, 45.0, 20, DEG, "rad", long_name="angle of attack"),
    Axis("lambda", "action", "1", 1.0, 2.0, 20, 1.0, "1", long_name="thrust factor"),
)

KNEES = ("forward", "backward")

RESTS = ("touchdown", "leg_length")

CONTACTS = ("unilateral", "bilateral_until_bottom", "coulomb")  #: (kernel codes 0, 1, 2)

FLIGHT_CONTROLS = ("pd", "computed_torque")

#: the Params fields that switch between modelling readings (shown in every report)
SWITCHES = ("contact", "friction_mu", "max_slide", "friction_load", "max_contacts",
            "flight_control", "knee", "rest", "hip_fail_height")



@dataclass(frozen=True)
class Params:
    """Monoped parameters (the paper's table; the switches as in the README), config units."""

    gravity: float = 9.81  # m/s^2
    base_mass: float = 65.0  # kg, a point mass at the hip
    thigh_length: float = 0.5  # l1, m
    thigh_mass: float = 10.0  # m1, kg
    thigh_inertia: float = 2.0  # j1, kg m^2 about the thigh's centre of mass (mid-link)
    shank_length: float = 0.5  # l2, m
    shank_mass: float = 5.0  # m2, kg
    shank_inertia: float = 2.0  # j2, kg m^2 about the shank's centre of mass (mid-link)
    rest_length: float = 0.85  # l0, resting length of the virtual leg, m
    torque_limit: float = 2000.0  # saturation per joint, Nm
    # flight gains [kp, kd] per joint: Nm/rad, Nm s/rad (pd) or 1/s^2, 1/s (computed_torque)
    hip_kp: float = 500.0
    hip_kd: float = 50.0
    knee_kp: float = 500.0
    knee_kd: float = 25.0
    stiffness: tuple[float, float, float, float] = (8000.0, 0.0, 0.0, 0.0)  # k_v, k11, k22, kij
    knee: str = "forward"  # switch: forward (th_K < 0, human-like) | backward
    rest: str = "touchdown"  # switch: rest configuration of the K term: touchdown | leg_length
    friction_mu: float | None = 0.8  # switch: the foot's friction; null: none (unilateral etc.)
    max_slide: float | None = 0.1  # switch (coulomb): a longer slide in one step is a fall, m
    friction_load: float = 0.1  # the foot is loaded at f_y >= this x the robot's weight
    hip_fail_height: float = 0.2  # m: hip height in stance at or below which the step falls
    contact: str = "coulomb"  # switch: coulomb | unilateral | bilateral_until_bottom
    max_contacts: int = 10  # more touchdowns than this in one step is a fall
    flight_control: str = "computed_torque"  # switch: computed_torque | pd


_POSITIVE = ("gravity", "base_mass", "thigh_length", "thigh_mass", "thigh_inertia",
             "shank_length", "shank_mass", "shank_inertia", "rest_length", "torque_limit")

_NONNEGATIVE = ("hip_kp", "hip_kd", "knee_kp", "knee_kd", "hip_fail_height", "friction_load")


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

def check(params: Params) -> list[str]:
    """Reasons these parameters cannot work, as 'model.<key>: reason'."""
    bad = [f"model.{k}: must be finite and > 0 (got {getattr(params, k)})" for k in _POSITIVE
           if not (_finite(getattr(params, k)) and getattr(params, k) > 0)]
    bad += [f"model.{k}: must be finite and >= 0 (got {getattr(params, k)})"
            for k in _NONNEGATIVE if not (_finite(getattr(params, k)) and getattr(params, k) >= 0)]
    if not bad:
        l1, l2, l0 = params.thigh_length, params.shank_length, params.rest_length
        if not abs(l1 - l2) < l0 < l1 + l2:
            bad.append(f"model.rest_length: must lie strictly between |l1 - l2| = {abs(l1 - l2)} "
                       f"and l1 + l2 = {l1 + l2} (got {l0})")
    st = tuple(params.stiffness)
    if len(st) != 4 or not all(_finite(v) for v in st):
        bad.append(f"model.stiffness: must be 4 finite numbers [k_v, k11, k22, kij] (got {st})")
    else:
        kv, k11, k22, kij = st
        if not kv > 0:
            bad.append(f"model.stiffness: k_v must be > 0 (got {kv})")
        if not (k11 >= 0 and k22 >= 0 and k11 * k22 - kij * kij >= 0):
            bad.append("model.stiffness: K = [[k11, kij], [kij, k22]] must be positive "
                       f"semi-definite (got k11={k11}, k22={k22}, kij={kij})")
    for key, allowed in (("knee", KNEES), ("rest", RESTS), ("contact", CONTACTS),
                         ("flight_control", FLIGHT_CONTROLS)):
        if getattr(params, key) not in allowed:
            bad.append(f"model.{key}: must be one of {', '.join(allowed)} "
                       f"(got {getattr(params, key)!r})")
    mu = params.friction_mu
    if mu is not None and not (_finite(mu) and mu > 0):
        bad.append(f"model.friction_mu: must be null or finite and > 0 (got {mu})")
    if params.contact == "coulomb" and mu is None:
        bad.append("model.friction_mu: contact coulomb slides where the friction cone ends: "
                   "give the foot's friction coefficient (e.g. 0.8), or choose a no-slip "
                   "reading (model.contact=unilateral or bilateral_until_bottom)")
    ms = params.max_slide
    if ms is not None and not (_finite(ms) and ms > 0):
        bad.append(f"model.max_slide: must be null or finite and > 0 (got {ms})")
    n = params.max_contacts
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        bad.append(f"model.max_contacts: must be an integer >= 1 (got {n})")
    return bad

def mechanics(params: Params) -> tuple[float, ...]:
    """P = (g, m_B, m1, m2, l1, l2, j1, j2), the argument of the generated functions."""
    p = params
    return tuple(float(v) for v in (p.gravity, p.base_mass, p.thigh_mass, p.shank_mass,
                                    p.thigh_length, p.shank_length, p.thigh_inertia,
                                    p.shank_inertia))

def weight(params: Params) -> float:
    """The robot's weight g (m_B + m1 + m2) [N]."""
    return params.gravity * (params.base_mass + params.thigh_mass + params.shank_mass)


def constants(params: Params) -> Constants:
    """The kernel's constants C of these parameters."""
    p = params
    kv, k11, k22, kij = (float(v) for v in tuple(p.stiffness))
    mu = math.nan if p.friction_mu is None else float(p.friction_mu)
    return Constants(*mechanics(p), float(p.rest_length), float(p.torque_limit), float(p.hip_kp),
            float(p.hip_kd), float(p.knee_kp), float(p.knee_kd), kv, k11, k22, kij,
            -1.0 if p.knee == "forward" else 1.0, float(RESTS.index(p.rest)), mu,
            float(p.hip_fail_height), float(CONTACTS.index(p.contact)),
            float(FLIGHT_CONTROLS.index(p.flight_control)), float(p.max_contacts),
            float(p.friction_load) * weight(p),
            math.inf if p.max_slide is None else float(p.max_slide))
