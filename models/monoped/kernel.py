"""The monoped's jitted kernel: one apex-to-apex step of every point of a batch (see
:mod:`models.monoped` for the model and its switches).

Everything the compiled functions read lives in this file, because numba's on-disk cache is
keyed by this file alone: the constants packed per parameter set (:class:`Constants`), the
failure codes, tolerances and step limits, and the generated mechanics' stamp
``_EOM_SHA256`` (:mod:`models.monoped.eom` is jitted code this cache does not track; the
derivation script writes its SHA-256 here, and :mod:`models.monoped.api` refuses to run if
stamp and file disagree).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from models import dop853
from models.base import DEG, FALL, INFEASIBLE, OK, REVERSAL
from models.monoped import eom

VERSION = "9"  # bump whenever results change: part of every monoped transition store's key

#: per-point diagnostics the transition store keeps beside the map (name -> unit; "code":
#: an integer code, named in FAILURE_CAUSES; "flag": 0 or 1)
DIAGNOSTICS = {
    "touchdown_angle_error": "rad",  # leg angle at the first touchdown minus alpha
    "touchdown_time": "s",  # flight 1's duration (the time the controller had to track)
    "max_friction_ratio": "1",  # largest |f_x / f_y| of the loaded pinned foot
    "peak_load_friction_ratio": "1",  # |f_x / f_y| where f_y peaks (at the integration nodes)
    "max_impulse_ratio": "1",  # largest |p_x / p_y| of the touchdown impulses (inf: p_y <= 0)
    "min_normal_force": "N",  # smallest pinned f_y before the bottom (< 0: a pull, see below)
    "slide_distance": "m",  # how far the foot slid on the ground (contact = coulomb)
    "contacts": "1",  # touchdowns in the step
    "apex_pose_error": "rad",  # max |joint angle - alpha = 0 pose| at the apex
    "apex_rate_error": "rad/s",  # max |joint rate| at the apex
    "apex_unsettled": "flag",  # 1: the leg is beyond APEX_TOLERANCE at the apex, else 0
    "peak_torque_demand": "Nm",  # largest |unsaturated joint torque| at the integration nodes
    "saturated_time": "s",  # time with a joint torque at its limit
    "failure_cause": "code",  # FAILURE_CAUSES
}

#: what ended a step (the ``failure_cause`` diagnostic); 0 for ok and infeasible points
FAILURE_CAUSES = {0: "none", 1: "reversal", 2: "body_ground", 3: "knee_ground", 4: "hip_low",
                  5: "knee_flip", 6: "no_flight", 7: "timeout", 8: "slip",
                  9: "pulling_impulse", 10: "max_contacts", 11: "contact_inconsistent",
                  12: "foot_ground", 13: "liftoff_blocked", 14: "stalled",
                  15: "contact_paradox", 16: "long_slide"}

(_NONE, _C_REVERSAL, _C_BODY, _C_KNEE, _C_HIP, _C_FLIP, _C_NOFLIGHT, _C_TIMEOUT, _C_SLIP,
 _C_PULL, _C_CONTACTS, _C_INCONSISTENT, _C_FOOT, _C_LIFTOFF, _C_STALLED,
 _C_PARADOX, _C_LONG_SLIDE) = range(17)

#: the apex deviation beyond which the leg has not settled (the ``apex_unsettled`` flag):
#: joint angle [rad], joint rate [rad/s]
APEX_TOLERANCE = (1.0 * DEG, 0.5)

KNEE_FLIP = 4  #: the knee angle th_K changed sign in stance

MAX_PHASE_TIME = 2.0  #: simulated seconds one phase may take before the step counts as a fall

#: integration steps one apex-to-apex step may take (a normal one takes a few hundred): a
#: safety net, a step that needs more counts as a fall ("stalled"; none on the paper's grids)
MAX_STEPS = 50_000

#: a joint's saturation switch found again after less than this [s] (the torque grazes its
#: limit, and each mode's event lies at the other's start), this many times in a row, drops
#: event location for that joint for the rest of the phase: its torque is then clipped
#: (mode 2), the same law without a located kink
GRAZE_TIME, GRAZE_REPEATS = 1e-12, 3

#: the coulomb contact's mode switched this many times in a row, each after less than
#: GRAZE_TIME: no mode holds (a Painleve-type indeterminacy), ``contact_paradox``
MAX_SWITCHES = 8

#: the ground below a foot that left it: its height there, less this [m] (the pinned foot
#: drifts by ~1e-12 m, and a foot that left the ground starts exactly on it)
FOOT_TOLERANCE = 1e-9

DT = 0.0175  #: default integration step [s] at tol = 1e-10 (step = DT (tol / 1e-10)^(1/8))

_EOM_SHA256 = "8095c4fd9dce4220afa6ed8fe54264c07b2030c401b1c24b99a3a4b030399c8d"


class Constants(NamedTuple):
    """What the kernel reads of one parameter set (all floats; built by
    :func:`models.monoped.params.constants`). The first eight are the mechanics P of the
    generated functions, ``C[:8]``."""

    g: float
    base_mass: float
    thigh_mass: float
    shank_mass: float
    l1: float
    l2: float
    j1: float
    j2: float
    l0: float  #: rest length of the virtual leg
    tau: float  #: torque limit per joint
    kp_hip: float
    kd_hip: float
    kp_knee: float
    kd_knee: float
    k_v: float
    k11: float
    k22: float
    kij: float
    knee_sign: float  #: -1 forward knee (th_K < 0), +1 backward
    rest: float  #: index into RESTS
    mu: float  #: friction limit (NaN: none)
    hip_fail: float  #: hip height at or below which stance falls
    contact: float  #: index into CONTACTS (2: coulomb, the complete contact)
    flight_control: float  #: index into FLIGHT_CONTROLS
    max_contacts: float
    load: float  #: normal force above which the foot counts as loaded [N]
    max_slide: float  #: the longest slide of one step [m] (inf: no limit)


# phases (U[0]); the air phases lie between a detachment and the next touchdown, before
# (AIR1) and after (AIR2) the bottom. U[7]: the foot's slip in stance under the coulomb contact
# (0 stick, +1 / -1 sliding forward / back).
FLIGHT1, STANCE1, STANCE2, FLIGHT2, AIR1, AIR2 = 0.0, 1.0, 2.0, 3.0, 4.0, 5.0
#: coulomb contact only: the flight controller's torques after liftoff hold the foot on the
#: ground (it sticks or slides) until its normal force reaches 0
LIFTING = 6.0
#: kinds of the events :func:`trace` reports
EVENTS = {0: "touchdown", 1: "detach", 2: "bottom", 3: "liftoff", 4: "apex", 5: "failure",
          6: "slip"}  #: slip: the coulomb contact's mode changed (a: the slip, 0 = stick)

# ---------------------------------------------------------------------------------------------
# DOP853 tableau (models.dop853); fixed step, 8th-order solution only.
_NS, _USES, _OUT = dop853.N_STAGES, dop853.USES, dop853.OUT
_AN, _BN = dop853.A, dop853.B
_AX = dop853.EXTRA_A
_DD = dop853.D  # the dense output's weights of the stages dop853.DENSE


@njit(cache=True, nogil=True)
def _ik(L, alpha, l1, l2, ks):
    """Joint angles (th_H, th_K) putting the foot at distance L, angle alpha from the vertical."""
    c = (L * L - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    tk = ks * math.acos(min(max(c, -1.0), 1.0))
    return alpha - math.atan2(l2 * math.sin(tk), l1 + l2 * math.cos(tk)), tk


@njit(cache=True, nogil=True)
def _chol(Mu):
    """Cholesky factor of the SPD 4x4 matrix given by its upper triangle."""
    a00, a01, a02, a03, a11, a12, a13, a22, a23, a33 = Mu
    l00 = math.sqrt(a00)
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    l33 = math.sqrt(a33 - l30 * l30 - l31 * l31 - l32 * l32)
    return (l00, l10, l11, l20, l21, l22, l30, l31, l32, l33)


@njit(cache=True, nogil=True)
def _csolve(L, b0, b1, b2, b3):
    """Solve M x = b with M = L L^T."""
    l00, l10, l11, l20, l21, l22, l30, l31, l32, l33 = L
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    y3 = (b3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return x0, x1, x2, x3


@njit(cache=True, nogil=True)
def _torque(raw, s, lim):
    """Joint torque in saturation mode s: 0 raw, +-1 +-lim, 2 clipped (no event location)."""
    if s == 0.0:
        return raw
    if s == 2.0:
        return min(max(raw, -lim), lim)
    return s * lim


@njit(cache=True, nogil=True)
def _raw_stance(z, C, lam, r0, r1, jl, dx, dy):
    """Unsaturated VMC torques lam (B J^T F_v - K dth), rest (r0, r1) or per C leg_length.

    jl = J[:, 2:] row by row, (dx, dy) = foot - hip."""
    leg = math.sqrt(dx * dx + dy * dy)
    s = -C.k_v * (leg - C.l0) / leg if leg > 0.0 else 0.0  # (a folded leg: no direction)
    fvx = s * dx
    fvy = s * dy
    if C.rest == 1.0:
        r0, r1 = _ik(C.l0, math.atan2(dx, -dy), C.l1, C.l2, C.knee_sign)
    d0 = z[2] - r0
    d1 = z[3] - r1
    return (lam * (jl[0] * fvx + jl[2] * fvy - (C.k11 * d0 + C.kij * d1)),
            lam * (jl[1] * fvx + jl[3] * fvy - (C.kij * d0 + C.k22 * d1)))




@njit(cache=True, nogil=True)
def _computed_torque(T, u0, u1):
    """The joint torques that give joint accelerations u with the foot free:
    tau = S u + h_l - A^T h_u / m (M, h in T)."""
    m, a00, a01, a10, a11, d00, d01, d11 = T[0], T[2], T[3], T[5], T[6], T[7], T[8], T[9]
    im = 1.0 / m
    s00 = d00 - (a00 * a00 + a10 * a10) * im
    s01 = d01 - (a00 * a01 + a10 * a11) * im
    s11 = d11 - (a01 * a01 + a11 * a11) * im
    return (s00 * u0 + s01 * u1 + T[12] - (a00 * T[10] + a10 * T[11]) * im,
            s01 * u0 + s11 * u1 + T[13] - (a01 * T[10] + a11 * T[11]) * im)


@njit(cache=True, nogil=True)
def _flight_law(z, C, r0, r1):
    """The flight controller's raw output to (r0, r1): torques (pd) or joint accelerations
    (computed_torque)."""
    return (C.kp_hip * (r0 - z[2]) - C.kd_hip * z[6], C.kp_knee * (r1 - z[3]) - C.kd_knee * z[7])


@njit(cache=True, nogil=True)
def _contact_law(z, C, U, T):
    """Raw joint torques between touchdown and the foot's leaving the ground, from the stance
    terms T: the stance controller's, or the flight controller's while lifting."""
    if U[0] == LIFTING:
        w0, w1 = _flight_law(z, C, U[2], U[3])
        return _computed_torque(T, w0, w1) if C.flight_control == 1.0 else (w0, w1)
    return _raw_stance(z, C, U[1], U[2], U[3], (T[14], T[15], T[16], T[17]), T[20], T[21])


@njit(cache=True, nogil=True)
def _free(z, T, w0, w1, s0, s1, lim, computed):
    """(dz/dt, f = 0, raw torques) with the foot free, from M and h in T (flight or stance
    terms) and raw torques w; ``computed``: w are joint accelerations, made torques by
    inverse dynamics. M = [[m I, A], [A^T, D]] (the base translates only): the Schur
    complement S = D - A^T A / m gives thdd = S^-1 (tau - h_l + A^T h_u / m)."""
    m, a00, a01, a10, a11, d00, d01, d11 = T[0], T[2], T[3], T[5], T[6], T[7], T[8], T[9]
    bu0, bu1 = -T[10], -T[11]
    im = 1.0 / m
    s00 = d00 - (a00 * a00 + a10 * a10) * im
    s01 = d01 - (a00 * a01 + a10 * a11) * im
    s11 = d11 - (a01 * a01 + a11 * a11) * im
    if computed:
        w0, w1 = _computed_torque(T, w0, w1)
    bl0 = _torque(w0, s0, lim) - T[12]
    bl1 = _torque(w1, s1, lim) - T[13]
    e0 = bl0 - (a00 * bu0 + a10 * bu1) * im
    e1 = bl1 - (a01 * bu0 + a11 * bu1) * im
    det = s00 * s11 - s01 * s01
    x2 = (s11 * e0 - s01 * e1) / det
    x3 = (s00 * e1 - s01 * e0) / det
    x0 = (bu0 - a00 * x2 - a01 * x3) * im
    x1 = (bu1 - a10 * x2 - a11 * x3) * im
    return (z[4], z[5], z[6], z[7], x0, x1, x2, x3), (0.0, 0.0), (w0, w1)


@njit(cache=True, nogil=True)
def _deriv(z, C, U):
    """(dz/dt (8), f (2), raw torques (2)) in mode U = (phase, lam, r0, r1, sat0, sat1, ground,
    slip).

    Flight (phases 0, 3): the flight controller to (r0, r1), foot free. Air (4, 5): the stance
    torques, foot free. Lifting (6): the flight controller's torques, the foot on the ground as
    in stance. Stance (1, 2): foot pinned, stance torques; the base is eliminated with
    the constraint (base acceleration b = -J_l thdd - Jdot qd, J = [I, J_l]):
    (D - A^T J_l - J_l^T A + m J_l^T J_l) thdd = r_l - J_l^T r_u + (A^T - m J_l^T) Jdot qd,
    f = m b + A thdd - r_u, with r = B^T tau - h. Sliding (slip s = +-1): the foot held on the
    ground only, f = (-s mu, 1) f_n (:func:`_slide`)."""
    return _deriv_at(z, _kin(z), C, U)


@njit(cache=True, nogil=True, inline="always")
def _kin(z):
    """(sin th_H, cos th_H, sin(th_H + th_K), cos(th_H + th_K)) of state z."""
    th, tk = z[2], z[3]
    return math.sin(th), math.cos(th), math.sin(th + tk), math.cos(th + tk)


@njit(cache=True, nogil=True)
def _deriv_at(z, kin, C, U):
    """:func:`_deriv` with the state's sines and cosines ``kin`` (:func:`_kin`) given."""
    P = C[:8]
    phase, r0, r1, s0, s1 = U[0], U[2], U[3], U[4], U[5]
    lim = C.tau
    thd, tkd = z[6], z[7]
    sn1, cs1, sn12, cs12 = kin
    if phase == FLIGHT1 or phase == FLIGHT2:
        T = eom.flight_terms(sn1, cs1, sn12, cs12, thd, tkd, P)
        w0, w1 = _flight_law(z, C, r0, r1)
        return _free(z, T, w0, w1, s0, s1, lim, C.flight_control == 1.0)
    T = eom.stance_terms(sn1, cs1, sn12, cs12, thd, tkd, P)
    jl = (T[14], T[15], T[16], T[17])
    w0, w1 = _contact_law(z, C, U, T)
    if phase == AIR1 or phase == AIR2:
        return _free(z, T, w0, w1, s0, s1, lim, False)
    if U[7] != 0.0:
        return _slide(z, T, w0, w1, s0, s1, lim, U[7] * C.mu)
    m, a00, a01, a10, a11, d00, d01, d11 = T[0], T[2], T[3], T[5], T[6], T[7], T[8], T[9]
    j00, j01, j10, j11 = jl
    jd0, jd1 = T[18], T[19]
    ru0, ru1 = -T[10], -T[11]
    rl0 = _torque(w0, s0, lim) - T[12]
    rl1 = _torque(w1, s1, lim) - T[13]
    # A^T J_l (2x2): [i][k] = sum_r A[r][i] J_l[r][k]
    q00 = a00 * j00 + a10 * j10
    q01 = a00 * j01 + a10 * j11
    q10 = a01 * j00 + a11 * j10
    q11 = a01 * j01 + a11 * j11
    n00 = d00 - 2.0 * q00 + m * (j00 * j00 + j10 * j10)
    n01 = d01 - q01 - q10 + m * (j00 * j01 + j10 * j11)
    n11 = d11 - 2.0 * q11 + m * (j01 * j01 + j11 * j11)
    e0 = rl0 - (j00 * ru0 + j10 * ru1) + (a00 - m * j00) * jd0 + (a10 - m * j10) * jd1
    e1 = rl1 - (j01 * ru0 + j11 * ru1) + (a01 - m * j01) * jd0 + (a11 - m * j11) * jd1
    det = n00 * n11 - n01 * n01
    x2 = (n11 * e0 - n01 * e1) / det
    x3 = (n00 * e1 - n01 * e0) / det
    x0 = -(j00 * x2 + j01 * x3) - jd0
    x1 = -(j10 * x2 + j11 * x3) - jd1
    f0 = m * x0 + a00 * x2 + a01 * x3 - ru0
    f1 = m * x1 + a10 * x2 + a11 * x3 - ru1
    return (z[4], z[5], z[6], z[7], x0, x1, x2, x3), (f0, f1), (w0, w1)

@njit(cache=True, nogil=True)
def _schur(T, b0, b1, b2, b3):
    """x = M^-1 b for M = [[m I, A], [A^T, D]] in the stance terms T (the Schur complement
    S = D - A^T A / m: x_l = S^-1 (b_l - A^T b_u / m), x_u = (b_u - A x_l) / m)."""
    m, a00, a01, a10, a11, d00, d01, d11 = T[0], T[2], T[3], T[5], T[6], T[7], T[8], T[9]
    im = 1.0 / m
    s00 = d00 - (a00 * a00 + a10 * a10) * im
    s01 = d01 - (a00 * a01 + a10 * a11) * im
    s11 = d11 - (a01 * a01 + a11 * a11) * im
    e0 = b2 - (a00 * b0 + a10 * b1) * im
    e1 = b3 - (a01 * b0 + a11 * b1) * im
    det = s00 * s11 - s01 * s01
    x2 = (s11 * e0 - s01 * e1) / det
    x3 = (s00 * e1 - s01 * e0) / det
    return (b0 - a00 * x2 - a01 * x3) * im, (b1 - a10 * x2 - a11 * x3) * im, x2, x3


@njit(cache=True, nogil=True)
def _slide(z, T, w0, w1, s0, s1, lim, smu):
    """(dz/dt, f, raw torques) of a foot sliding on the ground (smu = s mu): the contact force
    f = d f_n, d = (-s mu, 1), keeps the foot's normal acceleration 0,
    f_n = -(J_y M^-1 r + Jdot_y qd) / (J_y M^-1 J^T d), qdd = M^-1 (r + J^T d f_n)."""
    j00, j01, j10, j11 = T[14], T[15], T[16], T[17]
    q0, q1, q2, q3 = _schur(T, -T[10], -T[11], _torque(w0, s0, lim) - T[12],
                            _torque(w1, s1, lim) - T[13])
    d0 = -smu
    x0, x1, x2, x3 = _schur(T, d0, 1.0, j00 * d0 + j10, j01 * d0 + j11)
    fn = -(q1 + j10 * q2 + j11 * q3 + T[19]) / (x1 + j10 * x2 + j11 * x3)
    return ((z[4], z[5], z[6], z[7], q0 + x0 * fn, q1 + x1 * fn, q2 + x2 * fn, q3 + x3 * fn),
            (d0 * fn, fn), (w0, w1))


@njit(cache=True, nogil=True)
def _contact_terms(z, C, U):
    """(a0_t, a0_n, w00, w01, w11, v_t) of the foot on the ground in mode U's torques: its
    acceleration without contact force a0 = J M^-1 r + Jdot qd, W = J M^-1 J^T, and its
    slip velocity v_t = J_x qd."""
    P = C[:8]
    th, tk, thd, tkd = z[2], z[3], z[6], z[7]
    T = eom.stance_terms(math.sin(th), math.cos(th), math.sin(th + tk), math.cos(th + tk),
                         thd, tkd, P)
    j00, j01, j10, j11 = T[14], T[15], T[16], T[17]
    w0, w1 = _contact_law(z, C, U, T)
    q0, q1, q2, q3 = _schur(T, -T[10], -T[11], _torque(w0, U[4], C.tau) - T[12],
                            _torque(w1, U[5], C.tau) - T[13])
    x0, x1, x2, x3 = _schur(T, 1.0, 0.0, j00, j01)
    y0, y1, y2, y3 = _schur(T, 0.0, 1.0, j10, j11)
    return (q0 + j00 * q2 + j01 * q3 + T[18], q1 + j10 * q2 + j11 * q3 + T[19],
            x0 + j00 * x2 + j01 * x3, y0 + j00 * y2 + j01 * y3, y1 + j10 * y2 + j11 * y3,
            z[4] + j00 * thd + j01 * tkd)


@njit(cache=True, nogil=True, inline="always")
def _axpy(z, c, k):
    return (z[0] + c * k[0], z[1] + c * k[1], z[2] + c * k[2], z[3] + c * k[3],
            z[4] + c * k[4], z[5] + c * k[5], z[6] + c * k[6], z[7] + c * k[7])


@njit(cache=True, nogil=True, inline="always")
def _comb(ks, cs):
    k, c = ks[0], cs[0]
    d = (c * k[0], c * k[1], c * k[2], c * k[3], c * k[4], c * k[5], c * k[6], c * k[7])
    for i in range(1, len(ks)):
        d = _axpy(d, cs[i], ks[i])
    return d


@njit(cache=True, nogil=True, inline="always")
def _at(z, h, ks, cs):
    return _axpy(z, h, _comb(ks, cs))


@njit(cache=True, nogil=True)
def _joint_flow(e0, ed0, kp, kd, t):
    """(e, ed)(t) of e'' = -kp e - kd e': exp(A t) = e^(-kd t / 2) (c I + s (A + kd I / 2)),
    w^2 = kp - kd^2 / 4, c = cos(w t), s = sin(w t) / w (cosh, sinh for w^2 < 0; a series
    near w^2 t^2 = 0)."""
    w2 = kp - 0.25 * kd * kd
    x = w2 * t * t
    if abs(x) < 1e-2:
        c = 1.0 - x / 2.0 * (1.0 - x / 12.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0 * (
            1.0 - x / 90.0))))
        s = t * (1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0 * (
            1.0 - x / 110.0)))))
    elif w2 > 0.0:
        w = math.sqrt(w2)
        c, s = math.cos(w * t), math.sin(w * t) / w
    else:
        w = math.sqrt(-w2)
        c, s = math.cosh(w * t), math.sinh(w * t) / w
    d = math.exp(-0.5 * kd * t)
    return (d * (c * e0 + s * (0.5 * kd * e0 + ed0)),
            d * (c * ed0 - s * (kp * e0 + 0.5 * kd * ed0)))


@njit(cache=True, nogil=True)
def _com_offset(th, tk, thd, tkd, C):
    """The centre of mass's position and velocity relative to the hip, (o, od)."""
    m = C.base_mass + C.thigh_mass + C.shank_mass
    a = (0.5 * C.thigh_mass + C.shank_mass) * C.l1 / m
    b = 0.5 * C.shank_mass * C.l2 / m
    s1, c1, s12, c12 = math.sin(th), math.cos(th), math.sin(th + tk), math.cos(th + tk)
    return (a * s1 + b * s12, -a * c1 - b * c12,
            a * c1 * thd + b * c12 * (thd + tkd), a * s1 * thd + b * s12 * (thd + tkd))


@njit(cache=True, nogil=True)
def _flight_flow(z, t, C, U):
    """The exact flight of computed-torque control, both joints unsaturated: each joint error
    e = th - r obeys e'' = -kp e - kd e' (:func:`_joint_flow`), and the centre of mass
    falls freely, p_c(t) = p_c + v_c t - (0, g t^2 / 2); the hip is p_c less the offset."""
    e0, ed0 = _joint_flow(z[2] - U[2], z[6], C.kp_hip, C.kd_hip, t)
    e1, ed1 = _joint_flow(z[3] - U[3], z[7], C.kp_knee, C.kd_knee, t)
    ox, oy, ovx, ovy = _com_offset(z[2], z[3], z[6], z[7], C)
    th, tk = U[2] + e0, U[3] + e1
    nx, ny, nvx, nvy = _com_offset(th, tk, ed0, ed1, C)
    vcx, vcy = z[4] + ovx, z[5] + ovy  # the centre of mass's velocity at z
    return (z[0] + ox + vcx * t - nx, z[1] + oy + (vcy - 0.5 * C.g * t) * t - ny, th, tk,
            vcx - nvx, vcy - C.g * t - nvy, ed0, ed1)


@njit(cache=True, nogil=True, inline="always")
def _exact_flight(C, U):
    """Whether mode U's flight is computed-torque flight with both joints unsaturated (the
    flow is known in closed form, :func:`_flight_flow`)."""
    return ((U[0] == FLIGHT1 or U[0] == FLIGHT2) and C.flight_control == 1.0 and U[4] == 0.0
            and U[5] == 0.0)


@njit(cache=True, nogil=True)
def _rk_stages(z, k0, h, C, U):
    """One step of size h from z, k0 = dz/dt at z: exact in computed-torque flight with both
    joints unsaturated (:func:`_flight_flow`), else one 8th-order step (DOP853's 12 stages).
    Returns (z1, K), K the stages the 8th-order weights combine (k0, k5, ..., k11; all k0 in
    exact flight), from which :func:`_dense` builds the step's interpolant."""
    if _exact_flight(C, U):
        return _flight_flow(z, h, C, U), (k0, k0, k0, k0, k0, k0, k0, k0)
    k1 = _deriv(_at(z, h, (k0,), _AN[1]), C, U)[0]
    k2 = _deriv(_at(z, h, (k0, k1), _AN[2]), C, U)[0]
    k3 = _deriv(_at(z, h, (k0, k2), _AN[3]), C, U)[0]
    k4 = _deriv(_at(z, h, (k0, k2, k3), _AN[4]), C, U)[0]
    k5 = _deriv(_at(z, h, (k0, k3, k4), _AN[5]), C, U)[0]
    k6 = _deriv(_at(z, h, (k0, k3, k4, k5), _AN[6]), C, U)[0]
    k7 = _deriv(_at(z, h, (k0, k3, k4, k5, k6), _AN[7]), C, U)[0]
    k8 = _deriv(_at(z, h, (k0, k3, k4, k5, k6, k7), _AN[8]), C, U)[0]
    k9 = _deriv(_at(z, h, (k0, k3, k4, k5, k6, k7, k8), _AN[9]), C, U)[0]
    k10 = _deriv(_at(z, h, (k0, k3, k4, k5, k6, k7, k8, k9), _AN[10]), C, U)[0]
    k11 = _deriv(_at(z, h, (k0, k3, k4, k5, k6, k7, k8, k9, k10), _AN[11]), C, U)[0]
    K = (k0, k5, k6, k7, k8, k9, k10, k11)
    return _at(z, h, K, _BN), K


@njit(cache=True, nogil=True)
def _rk(z, k0, h, C, U):
    """The state after one step of size h from z (:func:`_rk_stages`)."""
    return _rk_stages(z, k0, h, C, U)[0]


@njit(cache=True, nogil=True)
def _dense(z, z1, K, k12, h, C, U):
    """DOP853's 7th-order interpolant of the step z -> z1 of size h (stages K, k12 = dz/dt
    at z1): its seven coefficient vectors F, z(x h) = z + F0 x + F1 x (1 - x) + ... (nested
    in x and 1 - x, :func:`_dense_at`). Three more derivative evaluations."""
    k0, k5, k6, k7, k8, k9, k10, k11 = K
    k13 = _deriv(_at(z, h, (k0, k6, k7, k8, k9, k10, k11, k12), _AX[0]), C, U)[0]
    k14 = _deriv(_at(z, h, (k0, k5, k6, k7, k10, k11, k12, k13), _AX[1]), C, U)[0]
    k15 = _deriv(_at(z, h, (k0, k5, k6, k7, k8, k12, k13, k14), _AX[2]), C, U)[0]
    ks = (k0, k5, k6, k7, k8, k9, k10, k11, k12, k13, k14, k15)
    dz = _axpy(z1, -1.0, z)
    f1 = _axpy(_comb((k0,), (h,)), -1.0, dz)
    f2 = _axpy(_comb((dz,), (2.0,)), -h, _axpy(k12, 1.0, k0))
    return (dz, f1, f2, _comb((_comb(ks, _DD[0]),), (h,)), _comb((_comb(ks, _DD[1]),), (h,)),
            _comb((_comb(ks, _DD[2]),), (h,)), _comb((_comb(ks, _DD[3]),), (h,)))


@njit(cache=True, nogil=True)
def _dense_at(z, F, x):
    """The interpolant of :func:`_dense` at fraction x of its step."""
    y = F[6]
    y = _comb((y,), (x,))
    y = _comb((_axpy(y, 1.0, F[5]),), (1.0 - x,))
    y = _comb((_axpy(y, 1.0, F[4]),), (x,))
    y = _comb((_axpy(y, 1.0, F[3]),), (1.0 - x,))
    y = _comb((_axpy(y, 1.0, F[2]),), (x,))
    y = _comb((_axpy(y, 1.0, F[1]),), (1.0 - x,))
    y = _comb((_axpy(y, 1.0, F[0]),), (x,))
    return _axpy(z, 1.0, y)


# guards: functions of the state that cross 0 at an event (> 0 before it); the failures from
# G_XDOT on
_NG = 9
G_PHASE, G_SAT0, G_SAT1, G_AUX, G_XDOT, G_GROUND, G_HIP, G_FLIP, G_FRICTION = range(_NG)


@njit(cache=True, nogil=True)
def _eval(z, C, U):
    """(dz/dt, f, raw torques, guards) at state z in mode U (:func:`_deriv`,
    :func:`_guards`), the sines and cosines computed once."""
    kin = _kin(z)
    d, f, w = _deriv_at(z, kin, C, U)
    return d, f, w, _guards_at(z, kin, f, w, C, U)


@njit(cache=True, nogil=True)
def _guards(z, f, w, C, U):
    """All guard values at state z (f, w: contact force and raw torques there)."""
    return _guards_at(z, _kin(z), f, w, C, U)


@njit(cache=True, nogil=True)
def _guards_at(z, kin, f, w, C, U):
    """All guard values at state z, its sines and cosines ``kin`` (:func:`_kin`; f, w:
    contact force and raw torques there).

    G_PHASE: flight 1 and air foot height above the ground (touchdown); stance 1 -ydot
    (bottom); stance 2 f_y (liftoff); flight 2 ydot (apex). G_AUX: stance 1 f_y (unilateral
    detachment); air 1 -ydot (bottom). G_SAT0/1: distance of joint torque to its saturation
    switch. Failures: G_XDOT xdot (reversal if < 0), G_GROUND body (flight 1), body or foot
    (flight 2) or knee (stance, air) height, G_HIP hip height above hip_fail_height, G_FLIP
    th_K on the knee's side, G_FRICTION max(mu f_y - |f_x|, loaded - f_y) (stance; failures if
    <= 0, except G_XDOT and G_FRICTION: < 0). Under the coulomb contact G_FRICTION switches
    the contact's mode instead: mu f_y - |f_x| while the foot sticks, s v_t + SLIP_TOL / 2 (its
    slip velocity along its slip s) while it slides."""
    phase, s0, s1 = U[0], U[4], U[5]
    lim = C.tau
    big = 1e300
    kn = eom.kinematics(kin[0], kin[1], kin[2], kin[3], C[:8])
    foot_y = z[1] + kn[3]
    g1 = lim - abs(w[0]) if s0 == 0.0 else (s0 * w[0] - lim if s0 != 2.0 else big)
    g2 = lim - abs(w[1]) if s1 == 0.0 else (s1 * w[1] - lim if s1 != 2.0 else big)
    if phase == FLIGHT1:
        return (foot_y, g1, g2, big, z[4], z[1], big, big, big)
    if phase == FLIGHT2:
        return (z[5], g1, g2, big, z[4], min(z[1], foot_y - U[6]), big, big, big)
    ky = z[1] + kn[1]
    if phase == AIR1 or phase == AIR2:
        return (foot_y - U[6], g1, g2,
                -z[5] if phase == AIR1 else big, z[4], ky, z[1] - C.hip_fail,
                C.knee_sign * z[3], big)
    g0 = -z[5] if phase == STANCE1 else f[1]
    aux = f[1] if phase == STANCE1 and C.contact != 1.0 else (z[5] if phase == LIFTING else big)
    mu = C.mu
    if C.contact == 2.0:
        if U[7] == 0.0:
            gf = mu * f[1] - abs(f[0])
        else:
            # half SLIP_TOL past 0: a slide that starts from rest with a rounding-sized slip
            # of the other sign does not stop at once; the stop's slip is still rest
            gf = U[7] * (z[4] + kn[4] * z[6] + kn[5] * z[7]) + 0.5 * SLIP_TOL
    else:
        gf = max(mu * f[1] - abs(f[0]), C.load - f[1]) if mu == mu else big
    return (g0, g1, g2, aux, z[4], ky, z[1] - C.hip_fail, C.knee_sign * z[3], gf)


@njit(cache=True, nogil=True)
def _state_guards(z, C, U):
    """The guards that depend on the state alone (f-based ones, G_FRICTION and the stance
    phases' f_y, are set to +inf): cheap to check at interior points of a step."""
    phase, lam, r0, r1 = U[0], U[1], U[2], U[3]
    big = 1e300
    kin = _kin(z)
    if (phase == FLIGHT1 or phase == FLIGHT2) and C.flight_control == 0.0:
        return _guards_at(z, kin, (0.0, 0.0), _flight_law(z, C, r0, r1), C, U)
    if phase != STANCE1 and phase != STANCE2:  # foot free: no force guards
        _, f, w = _deriv_at(z, kin, C, U)
        return _guards_at(z, kin, f, w, C, U)
    kn = eom.kinematics(kin[0], kin[1], kin[2], kin[3], C[:8])
    w = _raw_stance(z, C, lam, r0, r1, (kn[4], kn[5], kn[6], kn[7]), kn[2], kn[3])
    G = _guards_at(z, kin, (0.0, 1.0), w, C, U)
    return (G[0] if phase == STANCE1 else big, G[1], G[2], big, G[4], G[5], G[6], G[7], big)


@njit(cache=True, nogil=True)
def _rates(z, C, U):
    """Time derivatives of the position-like guards: (touchdown foot height in flight 1 and
    air, body / foot / knee height, hip height, knee angle); 0 where not used. With xddot taken
    from the step's slopes by the caller."""
    return _rates_at(z, _kin(z), C, U)


@njit(cache=True, nogil=True)
def _rates_at(z, kin, C, U):
    """:func:`_rates` with the state's sines and cosines ``kin`` given."""
    l1, l2 = C.l1, C.l2
    phase = U[0]
    if phase == FLIGHT1 or phase == FLIGHT2:
        fd = z[5] + l1 * kin[0] * z[6] + l2 * kin[2] * (z[6] + z[7])
        if phase == FLIGHT1:
            return (fd, z[5], 0.0, 0.0)
        foot = z[1] + eom.kinematics(kin[0], kin[1], kin[2], kin[3], C[:8])[3] - U[6]
        return (0.0, fd if foot < z[1] else z[5], 0.0, 0.0)
    kd = z[5] + l1 * kin[0] * z[6]
    if phase == AIR1 or phase == AIR2:
        fd = kd + l2 * kin[2] * (z[6] + z[7])
        return (fd, kd, z[5], C.knee_sign * z[7])
    return (0.0, kd, z[5], C.knee_sign * z[7])

@njit(cache=True, nogil=True)
def _dip(g0, d0, g1, d1, h):
    """Fraction th in (0, 1) of the step where the cubic Hermite interpolant of a guard
    (values g0, g1 > 0, rates d0 < 0 < d1) has its minimum, if that minimum is <= 0; else 2."""
    D0 = h * d0
    D1 = h * d1
    a = 2.0 * g0 - 2.0 * g1 + D0 + D1
    b = -3.0 * g0 + 3.0 * g1 - 2.0 * D0 - D1
    lo, hi = 0.0, 1.0
    for _ in range(40):  # p'(th) = 3 a th^2 + 2 b th + D0 goes from < 0 to > 0
        th = 0.5 * (lo + hi)
        if (3.0 * a * th + 2.0 * b) * th + D0 < 0.0:
            lo = th
        else:
            hi = th
    th = hi
    return th if ((a * th + b) * th + D0) * th + g0 <= 0.0 else 2.0


@njit(cache=True, nogil=True, inline="always")
def _crossed(i, g):
    return g < 0.0 if i == G_XDOT or i == G_FRICTION else g <= 0.0


@njit(cache=True, nogil=True)
def _reads_force(i, C, U):
    """Whether guard i of :func:`_guards` in mode U reads the contact force or the torques
    (else it is a function of the state alone, and no derivative is evaluated for it)."""
    phase = U[0]
    if i == G_SAT0:
        return U[4] != 2.0
    if i == G_SAT1:
        return U[5] != 2.0
    if i == G_PHASE:
        return phase == STANCE2 or phase == LIFTING
    if i == G_AUX:
        return phase == STANCE1 and C.contact != 1.0
    if i == G_FRICTION:
        contact = phase == STANCE1 or phase == STANCE2 or phase == LIFTING
        return contact and not (C.contact == 2.0 and U[7] != 0.0)
    return False


@njit(cache=True, nogil=True)
def _guard(z, C, U, i):
    """Guard i at state z (the derivative evaluated only if the guard reads the force)."""
    if not _reads_force(i, C, U):
        return _guards(z, (0.0, 1.0), (0.0, 0.0), C, U)[i]
    return _eval(z, C, U)[3][i]


@njit(cache=True, nogil=True)
def _hermite(z, k0, z1, k1, h, th):
    """Cubic Hermite interpolant of the step z -> z1 (slopes k0, k1) at fraction th."""
    a = (1.0 + 2.0 * th) * (1.0 - th) ** 2
    b = th * (1.0 - th) ** 2 * h
    c = th * th * (3.0 - 2.0 * th)
    d = th * th * (th - 1.0) * h
    return _comb((z, k0, z1, k1), (a, b, c, d))


@njit(cache=True, nogil=True)
def _locate(z, k0, z1, k1, K, h, g0, g1, C, U, i):
    """Step size s in (0, h] at which guard i crosses 0 on the step z -> z1 (stages K, k1 =
    dz/dt at z1), and the state there.

    g(0) = g0 is not crossed, g(h) = g1 is. 1. The root on the step's continuous solution:
    DOP853's 7th-order dense output (the exact flow in computed-torque flight), by the
    Illinois method on the fraction of the step, to 1e-8 of it. 2. The root on the true step
    (one step of the method per iteration, from that root): Newton with the guard's rate
    along the flow, dg/ds = grad g . f(z(s)) (a difference along f), aimed half the
    tolerance past the root so that it lands on the crossed side, inside a bracket that every
    evaluation narrows (regula falsi if a step leaves it; bisection if 40 iterations did not
    converge). A Newton correction ds within 1e-7 h is taken as the Euler step z(s) + ds
    f(z(s)) rather than another step of the method: off the true step by ds^2 |z''| / 2 plus
    ds times the rate at which the step's own local error changes with its size (below 1e-13,
    and s within 1e-13 h of the true step's root, wherever the step is accurate; in a step
    whose local error is 1e-6, up to 5e-12 and 6e-13 h). The returned s is on the crossed
    side, within 1e-13 h of the root of the solution the simulation continues from."""
    tol = 1e-13 * h
    if _exact_flight(C, U):  # the flow itself: the root to the tolerance, nothing to correct
        F = (z, z, z, z, z, z, z)
        lim = 1e-13
    else:
        F = _dense(z, z1, K, k1, h, C, U)
        lim = 1e-8  # the true step corrects the interpolant's error (about 1e-8 of a step)
    lo, hi, glo, ghi = 0.0, 1.0, g0, g1
    zhi = z1
    side = 0
    x = 1.0
    for it in range(100):
        if it < 60:
            x = hi - ghi * (hi - lo) / (ghi - glo)
            if not (lo < x < hi):
                x = 0.5 * (lo + hi)
        else:
            x = 0.5 * (lo + hi)
        zs = _flight_flow(z, x * h, C, U) if _exact_flight(C, U) else _dense_at(z, F, x)
        gs = _guard(zs, C, U, i)
        if _crossed(i, gs):
            hi, ghi, zhi = x, gs, zs
            if side == 1:
                glo *= 0.5
            side = 1
        else:
            lo, glo = x, gs
            if side == -1:
                ghi *= 0.5
            side = -1
        if hi - lo <= lim:
            break
    if _exact_flight(C, U):
        return hi * h, zhi
    s = x * h
    lo, hi, glo, ghi, zhi = 0.0, h, g0, g1, z1
    eps = 1e-7 * h
    for it in range(100):
        if it >= 40:  # not converged: a guard the method resolves badly (e.g. a foot that
            s = 0.5 * (lo + hi)  # bounces by nanometres), so bisect the bracket
        elif not (lo < s < hi):
            s = hi - ghi * (hi - lo) / (ghi - glo)
            if not (lo < s < hi):
                s = 0.5 * (lo + hi)
        zs = _rk(z, k0, s, C, U)
        d, f, w, gs = _eval(zs, C, U)
        gs = gs[i]
        if _crossed(i, gs):
            hi, ghi, zhi = s, gs, zs
        else:
            lo, glo = s, gs
        if hi - lo <= tol or gs == 0.0 and hi == s:
            break
        if it >= 40:
            continue
        rate = (_guard(_axpy(zs, eps, d), C, U, i) - gs) / eps
        ds = -gs / rate + 0.5 * tol if rate != 0.0 else np.inf
        if abs(ds) <= 1e-7 * h:  # near: an Euler step from zs, off the true step by O(ds^2)
            e = ds
            for _ in range(4):
                if not (lo < s + e <= hi):
                    break
                ze = _axpy(zs, e, d)
                if _crossed(i, _guard(ze, C, U, i)):
                    return s + e, ze
                e += tol
        s_new = s + ds
        if abs(ds) <= tol:  # converged
            if hi == s:
                break
            s_new = s + tol  # on the uncrossed side: step just across
        s = s_new
    return hi, zhi


@njit(cache=True, nogil=True)
def _impact(z, C):
    """Plastic impact of the foot: the post-impact state and the impulse Lambda (2)."""
    P = C[:8]
    th, tk = z[2], z[3]
    L = _chol(eom.mass_matrix(th, tk, P))
    J = eom.foot_jacobian(th, tk, P)
    u0, u1, u2, u3 = _csolve(L, J[0], J[1], J[2], J[3])
    v0, v1, v2, v3 = _csolve(L, J[4], J[5], J[6], J[7])
    w00 = J[0] * u0 + J[1] * u1 + J[2] * u2 + J[3] * u3
    w01 = J[0] * v0 + J[1] * v1 + J[2] * v2 + J[3] * v3
    w11 = J[4] * v0 + J[5] * v1 + J[6] * v2 + J[7] * v3
    c0 = -(J[0] * z[4] + J[1] * z[5] + J[2] * z[6] + J[3] * z[7])
    c1 = -(J[4] * z[4] + J[5] * z[5] + J[6] * z[6] + J[7] * z[7])
    det = w00 * w11 - w01 * w01
    p0 = (w11 * c0 - w01 * c1) / det
    p1 = (w00 * c1 - w01 * c0) / det
    return ((z[0], z[1], z[2], z[3], z[4] + u0 * p0 + v0 * p1, z[5] + u1 * p0 + v1 * p1,
             z[6] + u2 * p0 + v2 * p1, z[7] + u3 * p0 + v3 * p1), (p0, p1))


# ---------------------------------------------------------------------------------------------
# The planar point contact with Coulomb friction, in the contact's own coordinates (index 0
# tangential, 1 normal): the stance modes and the frictional impact (the math and its
# references: models.monoped.contact, which re-exports these).

SEPARATE, STICK, SLIDE_FORWARD, SLIDE_BACK, PARADOX = 0, 1, 2, 3, 4
#: mode names, by code
MODES = {SEPARATE: "separate", STICK: "stick", SLIDE_FORWARD: "slide forward",
         SLIDE_BACK: "slide back", PARADOX: "contact paradox"}


@njit(cache=True, nogil=True)
def _slide_mode(s: float) -> int:
    return SLIDE_FORWARD if s > 0 else SLIDE_BACK


@njit(cache=True, nogil=True)
def contact_force(a0t: float, a0n: float, w00: float, w01: float, w11: float, mu: float,
                  v_t: float, slip_tol: float) -> tuple[int, float, float, bool]:
    """(mode, f_t, f_n, ambiguous) of the contact with free acceleration a0 and slip velocity
    v_t (|v_t| <= slip_tol: not sliding); ``ambiguous``: more than one mode was consistent."""
    found = 0
    mode, ft, fn = PARADOX, 0.0, 0.0
    if abs(v_t) > slip_tol:  # sliding: its direction is its velocity's
        s = 1.0 if v_t > 0 else -1.0
        d = w11 - s * mu * w01
        if d != 0.0 and -a0n / d > 0.0:
            mode, ft, fn, found = _slide_mode(s), s * mu * a0n / d, -a0n / d, 1
        if a0n >= 0.0:  # separating is consistent (too, where d < 0: Painleve)
            if found == 0:
                mode, ft, fn = SEPARATE, 0.0, 0.0
            found += 1
        return mode, ft, fn, found > 1
    det = w00 * w11 - w01 * w01
    st = -(w11 * a0t - w01 * a0n) / det
    sn = -(w00 * a0n - w01 * a0t) / det
    if sn > 0.0 and abs(st) <= mu * sn:
        mode, ft, fn, found = STICK, st, sn, 1
    for s in (1.0, -1.0):
        d = w11 - s * mu * w01
        if d == 0.0:
            continue
        fn_s = -a0n / d
        at = a0t + (w01 - s * mu * w00) * fn_s
        if fn_s > 0.0 and s * at > 0.0:
            if found == 0:
                mode, ft, fn = _slide_mode(s), -s * mu * fn_s, fn_s
            found += 1
    if a0n >= 0.0:
        if found == 0:
            mode, ft, fn = SEPARATE, 0.0, 0.0
        found += 1
    return mode, ft, fn, found > 1


@njit(cache=True, nogil=True)
def frictional_impact(v_t: float, v_n: float, w00: float, w01: float, w11: float, mu: float
           ) -> tuple[int, float, float]:
    """(mode after, P_t, P_n) of a plastic impact with Coulomb friction of a contact
    approaching at (v_t, v_n < 0): STICK (it ends at rest), SLIDE_FORWARD / SLIDE_BACK (it
    ends sliding that way), or PARADOX (the normal velocity cannot be brought to 0)."""
    pt, pn = 0.0, 0.0
    if v_t == 0.0:  # at rest tangentially: stick if the cone holds the impulse
        s = 0.0
    else:
        s = 1.0 if v_t > 0 else -1.0
    for _ in range(3):  # a slide, a stop, then a stick or a slide back
        if s == 0.0:
            r = -w01 / w00  # dP_t / dp that keeps v_t = 0
            if abs(r) <= mu:
                dn = w11 + w01 * r
                dp = -v_n / dn
                return STICK, pt + r * dp, pn + dp
            s = 1.0 if w01 > 0 else -1.0  # slides back: its acceleration's direction
        dn = w11 - s * mu * w01  # dv_n / dp while sliding
        dt = w01 - s * mu * w00  # dv_t / dp while sliding
        if dn <= 0.0:
            return PARADOX, pt, pn
        to_end = -v_n / dn
        to_stop = -v_t / dt if dt != 0.0 and v_t != 0.0 else math.inf
        if not 0.0 < to_stop < to_end:  # slides to the end of the compression
            return _slide_mode(s), pt - s * mu * to_end, pn + to_end
        pt, pn = pt - s * mu * to_stop, pn + to_stop
        v_n += dn * to_stop
        v_t, s = 0.0, 0.0
    return PARADOX, pt, pn


@njit(cache=True, nogil=True)
def _sat_mode(w, lim):
    return 0.0 if abs(w) < lim else (1.0 if w > 0.0 else -1.0)



@njit(cache=True, nogil=True)
def _enter(z, C, phase, lam, r0, r1, ground):
    """Mode U of a phase starting at z (saturation modes from the raw torques there; the foot
    sticking)."""
    U = (phase, lam, r0, r1, 0.0, 0.0, ground, 0.0)
    w = _deriv(z, C, U)[2]
    return (phase, lam, r0, r1, _sat_mode(w[0], C.tau), _sat_mode(w[1], C.tau), ground, 0.0)


SLIP_TOL = 1e-9  #: [m/s] a slip velocity at most this is rest (the mode is chosen from rest)
SEPARATING, NO_MODE = 2.0, 3.0  #: :func:`_slip_of`'s codes besides a slip of 0, +1, -1


@njit(cache=True, nogil=True)
def _slip_of(z, C, U):
    """The coulomb contact's consistent mode at z in U's torques (:func:`contact_force`): the
    slip 0 (stick), +1 / -1 (sliding), SEPARATING, or NO_MODE (a Painleve case)."""
    a0t, a0n, w00, w01, w11, vt = _contact_terms(z, C, U)
    mode = contact_force(a0t, a0n, w00, w01, w11, C.mu, vt, SLIP_TOL)[0]
    if mode == STICK:
        return 0.0
    if mode == SLIDE_FORWARD:
        return 1.0
    if mode == SLIDE_BACK:
        return -1.0
    return SEPARATING if mode == SEPARATE else NO_MODE


@njit(cache=True, nogil=True)
def _slip_event(z, C, U):
    """The coulomb contact's next mode where G_FRICTION crossed (codes as :func:`_slip_of`).
    Sliding, the slip stopped: the mode from rest (:func:`_slip_of`). Sticking, the force left
    the cone: the foot slides against the stick force's tangential part, s = -sign(f_t), with
    f_n = -a0_n / (w11 - s mu w01) > 0; else it separates if a0_n >= 0, and no mode is
    consistent otherwise (choosing by the force's side, not by the sign of an acceleration
    that is 0 at the switch, keeps the choice robust to rounding)."""
    if U[7] != 0.0:
        return _slip_of(z, C, _with_slip(U, 0.0))  # from rest
    a0t, a0n, w00, w01, w11, vt = _contact_terms(z, C, U)
    st = -(w11 * a0t - w01 * a0n) / (w00 * w11 - w01 * w01)  # the stick force's f_t
    mu = C.mu
    s = -1.0 if st > 0.0 else 1.0
    d = w11 - s * mu * w01
    if d > 0.0 and -a0n / d > 0.0:
        return s
    return SEPARATING if a0n >= 0.0 else NO_MODE


@njit(cache=True, nogil=True)
def _impulse_terms(z, C):
    """(J, M^-1 J_x^T, M^-1 J_y^T, w00, w01, w11) of the foot at z: an impulse P on it changes
    qd by M^-1 J^T P and its velocity by W P, W = J M^-1 J^T."""
    P = C[:8]
    L = _chol(eom.mass_matrix(z[2], z[3], P))
    J = eom.foot_jacobian(z[2], z[3], P)
    u = _csolve(L, J[0], J[1], J[2], J[3])
    v = _csolve(L, J[4], J[5], J[6], J[7])
    w00 = J[0] * u[0] + J[1] * u[1] + J[2] * u[2] + J[3] * u[3]
    w01 = J[0] * v[0] + J[1] * v[1] + J[2] * v[2] + J[3] * v[3]
    w11 = J[4] * v[0] + J[5] * v[1] + J[6] * v[2] + J[7] * v[3]
    return J, u, v, w00, w01, w11


@njit(cache=True, nogil=True)
def _at_rest(z, C):
    """z with the foot's slip velocity (at most SLIP_TOL, rounding) taken out by the
    tangential impulse that keeps its normal velocity: P = W^-1 (-v_t, 0), qd += M^-1 J^T P.
    A foot that sticks, or slides on from rest, starts from v_t = 0 exactly, so its mode
    guard does not start on the wrong side of 0."""
    J, (u0, u1, u2, u3), (v0, v1, v2, v3), w00, w01, w11 = _impulse_terms(z, C)
    vt = J[0] * z[4] + J[1] * z[5] + J[2] * z[6] + J[3] * z[7]
    det = w00 * w11 - w01 * w01
    p0, p1 = -w11 * vt / det, w01 * vt / det
    return (z[0], z[1], z[2], z[3], z[4] + u0 * p0 + v0 * p1, z[5] + u1 * p0 + v1 * p1,
            z[6] + u2 * p0 + v2 * p1, z[7] + u3 * p0 + v3 * p1)


@njit(cache=True, nogil=True)
def _with_slip(U, slip):
    return (U[0], U[1], U[2], U[3], U[4], U[5], U[6], slip)


@njit(cache=True, nogil=True)
def _coulomb_impact(z, C):
    """Plastic impact of the foot with Coulomb friction (:func:`frictional_impact`): the
    post-impact state, the impulse (2) and the mode it ends in."""
    J, (u0, u1, u2, u3), (v0, v1, v2, v3), w00, w01, w11 = _impulse_terms(z, C)
    vt = J[0] * z[4] + J[1] * z[5] + J[2] * z[6] + J[3] * z[7]
    vn = J[4] * z[4] + J[5] * z[5] + J[6] * z[6] + J[7] * z[7]
    mode, p0, p1 = frictional_impact(vt, vn, w00, w01, w11, C.mu)
    return ((z[0], z[1], z[2], z[3], z[4] + u0 * p0 + v0 * p1, z[5] + u1 * p0 + v1 * p1,
             z[6] + u2 * p0 + v2 * p1, z[7] + u3 * p0 + v3 * p1), (p0, p1), mode)


_FAIL_CODE = (OK, OK, OK, OK, REVERSAL, FALL, FALL, KNEE_FLIP, FALL)
_GOLD = 0.6180339887498949


@njit(cache=True, nogil=True)
def _replace(G, i, g):
    """The guard tuple G with guard i set to g."""
    return (g if i == 0 else G[0], g if i == 1 else G[1], g if i == 2 else G[2],
            g if i == 3 else G[3], g if i == 4 else G[4], g if i == 5 else G[5],
            g if i == 6 else G[6], g if i == 7 else G[7], g if i == 8 else G[8])


@njit(cache=True, nogil=True)
def _cause(i, z, C, U):
    """The failure cause of failure guard i crossed at z."""
    if i == G_XDOT:
        return _C_REVERSAL
    if i == G_GROUND:
        if U[0] == FLIGHT1:
            return _C_BODY
        if U[0] == FLIGHT2:
            foot = eom.foot(z[0], z[1], z[2], z[3], C[:8])[1] - U[6]
            return _C_FOOT if foot <= z[1] else _C_BODY
        return _C_KNEE
    if i == G_HIP:
        return _C_HIP
    if i == G_FLIP:
        return _C_FLIP
    return _C_SLIP


@njit(cache=True, nogil=True)
def _ratio(f, loaded):
    """|f_x / f_y| of a loaded foot (f_y >= loaded), else -1."""
    return abs(f[0] / f[1]) if f[1] >= loaded else -1.0


@njit(cache=True, nogil=True)
def _force_at(z, k0, z1, k1, h, th, C, U):
    return _deriv(_hermite(z, k0, z1, k1, h, th), C, U)[1]


@njit(cache=True, nogil=True)
def _load_edge(z, k0, z1, k1, h, lo, flo, hi, C, U, loaded):
    """Where f_y crosses ``loaded`` between fractions lo and hi of a contact step (flo:
    f_y - loaded at lo), by 24 bisections on the step's Hermite interpolant (to 6e-8 of the
    step): (|f_x / f_y|, fraction) at the loaded side of the crossing."""
    q, tq = -1.0, lo
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        fm = _force_at(z, k0, z1, k1, h, mid, C, U)
        if (fm[1] - loaded >= 0.0) == (flo >= 0.0):
            lo, flo = mid, fm[1] - loaded
        else:
            hi = mid
        if fm[1] >= loaded:
            q, tq = abs(fm[0] / fm[1]), mid
    return q, tq


@njit(cache=True, nogil=True)
def _golden_ratio(z, k0, z1, k1, h, a, b, C, U, loaded):
    """Largest loaded ratio on [a, b] of the step's interpolant by 20 golden-section
    iterations (to 1e-4 of [a, b]): (q, th)."""
    c = b - _GOLD * (b - a)
    d = a + _GOLD * (b - a)
    qc = _ratio(_force_at(z, k0, z1, k1, h, c, C, U), loaded)
    qd = _ratio(_force_at(z, k0, z1, k1, h, d, C, U), loaded)
    for _ in range(20):
        if qc > qd:
            b, d, qd = d, c, qc
            c = b - _GOLD * (b - a)
            qc = _ratio(_force_at(z, k0, z1, k1, h, c, C, U), loaded)
        else:
            a, c, qc = c, d, qd
            d = a + _GOLD * (b - a)
            qd = _ratio(_force_at(z, k0, z1, k1, h, d, C, U), loaded)
    return (qc, c) if qc > qd else (qd, d)


@njit(cache=True, nogil=True)
def _ratio_max(z, k0, fa, z1, k1, fb, h, C, U, loaded, floor, f_h, have_h):
    """The largest loaded |f_x / f_y| over a contact step's Hermite interpolant, where it lies
    (fraction of the step) and f_y at the step's midpoint: (q, th, f_y(1/2)); -1 if the foot
    is never loaded. fa, fb: the forces at the step's ends. The ratio is sampled at 0, 1/4,
    1/2, 3/4 and 1; the maximum lies at a sample, at an interior local maximum (bracketed by
    the largest interior sample and its neighbours, or between the largest end sample and
    its neighbour when the parabola through the last three samples peaks there: located by
    golden section), or where f_y crosses the load threshold (located by bisection: the
    ratio is largest there when f_x stays finite as f_y falls). The searches run only where
    they can exceed ``floor`` (the largest ratio known so far: only the step's maximum above
    it matters), so the samples' own maximum is returned otherwise. ``f_h``: the force at
    the midpoint if ``have_h`` (already evaluated by the caller). A sliding foot's force
    is (-s mu, 1) f_n: its ratio is mu wherever it is loaded, so a loaded end or midpoint
    gives the maximum."""
    f2 = f_h if have_h else _force_at(z, k0, z1, k1, h, 0.5, C, U)
    if C.contact == 2.0 and U[7] != 0.0:
        qa, qm, qb = _ratio(fa, loaded), _ratio(f2, loaded), _ratio(fb, loaded)
        if qm >= 0.0 and qm >= qa and qm >= qb:
            return qm, 0.5, f2[1]
        if qa >= 0.0 or qb >= 0.0:
            return (qa, 0.0, f2[1]) if qa >= qb else (qb, 1.0, f2[1])
    f1 = _force_at(z, k0, z1, k1, h, 0.25, C, U)
    f3 = _force_at(z, k0, z1, k1, h, 0.75, C, U)
    fys = (fa[1], f1[1], f2[1], f3[1], fb[1])
    qs = (_ratio(fa, loaded), _ratio(f1, loaded), _ratio(f2, loaded), _ratio(f3, loaded),
          _ratio(fb, loaded))
    k = 0
    for j in range(1, 5):
        if qs[j] > qs[k]:
            k = j
    q, tq = qs[k], 0.25 * k
    fxs = (abs(fa[0]), abs(f1[0]), abs(f2[0]), abs(f3[0]), abs(fb[0]))
    for j in range(4):  # the load threshold crossed between two samples
        if ((fys[j] >= loaded) != (fys[j + 1] >= loaded)
                and 1.5 * max(fxs[j], fxs[j + 1]) > floor * loaded):
            qe, te = _load_edge(z, k0, z1, k1, h, 0.25 * j, fys[j] - loaded, 0.25 * (j + 1),
                                C, U, loaded)
            if qe > q:
                q, tq = qe, te
    lo, hi = -1.0, -1.0
    if qs[k] < floor * (1.0 - 1e-2):
        pass  # the step's maximum lies near its largest sample: it cannot exceed the floor
    elif 0 < k < 4:
        lo, hi = 0.25 * (k - 1), 0.25 * (k + 1)
    elif qs[k] >= 0.0:  # the largest sample at an end: a maximum just inside it?
        j = 1 if k == 0 else 3
        if qs[j] >= 0.0 and qs[2] >= 0.0 and 2.0 * qs[j] > qs[k] + qs[2]:  # concave there
            lo, hi = (0.0, 0.25) if k == 0 else (0.75, 1.0)
    if lo >= 0.0:
        qg, tg = _golden_ratio(z, k0, z1, k1, h, lo, hi, C, U, loaded)
        if qg > q:
            q, tq = qg, tg
    return q, tq, f2[1]


@njit(cache=True, nogil=True)
def _guard_min(z, k0, z1, k1, h, C, U, i):
    """Fraction of the step where guard i is smallest on the step's Hermite interpolant (20
    golden-section iterations), if it is crossed there; else 2."""
    a, b = 0.0, 1.0
    c = b - _GOLD * (b - a)
    d = a + _GOLD * (b - a)
    gc = _guard(_hermite(z, k0, z1, k1, h, c), C, U, i)
    gd = _guard(_hermite(z, k0, z1, k1, h, d), C, U, i)
    for _ in range(20):
        if gc < gd:
            b, d, gd = d, c, gc
            c = b - _GOLD * (b - a)
            gc = _guard(_hermite(z, k0, z1, k1, h, c), C, U, i)
        else:
            a, c, gc = c, d, gd
            d = a + _GOLD * (b - a)
            gd = _guard(_hermite(z, k0, z1, k1, h, d), C, U, i)
    g, th = (gc, c) if gc < gd else (gd, d)
    return th if _crossed(i, g) else 2.0


@njit(cache=True, nogil=True)
def _true_guard_min(z, k0, h, a, b, C, U, i):
    """As :func:`_guard_min` on the true step (one 8th-order step per iteration, 24 of them),
    between fractions a and b of it."""
    c = b - _GOLD * (b - a)
    d = a + _GOLD * (b - a)
    gc = _guard(_rk(z, k0, c * h, C, U), C, U, i)
    gd = _guard(_rk(z, k0, d * h, C, U), C, U, i)
    for _ in range(24):
        if gc < gd:
            b, d, gd = d, c, gc
            c = b - _GOLD * (b - a)
            gc = _guard(_rk(z, k0, c * h, C, U), C, U, i)
        else:
            a, c, gc = c, d, gd
            d = a + _GOLD * (b - a)
            gd = _guard(_rk(z, k0, d * h, C, U), C, U, i)
    g, th = (gc, c) if gc < gd else (gd, d)
    return th if _crossed(i, g) and th > 0.0 else 2.0


@njit(cache=True, nogil=True)
def _force_dip(z, k0, z1, k1, h, ga, gm, gb, C, U, i):
    """Fraction of the step where guard i (values ga, gm, gb at 0, 1/2, 1, not crossed at the
    ends) dips across 0 and back, if the parabola through the three values dips below a
    quarter of the smaller end's and the crossing is confirmed on the true step; else 2."""
    if not (ga < 1e299) or _crossed(i, ga) or _crossed(i, gb):
        return 2.0
    A = 2.0 * (ga + gb - 2.0 * gm)
    B = gb - ga - A
    v = -B / (2.0 * A) if A > 0.0 else -1.0
    if not (0.0 < v < 1.0 and ga + v * (B + A * v) < 0.25 * min(ga, gb)):
        return 2.0
    tg = _guard_min(z, k0, z1, k1, h, C, U, i)
    if 0.0 < tg < 1.0 and not _crossed(i, _guard(_rk(z, k0, tg * h, C, U), C, U, i)):
        tg = _true_guard_min(z, k0, h, max(0.0, tg - 0.05), min(1.0, tg + 0.05), C, U, i)
    return tg if 0.0 < tg < 1.0 else 2.0


@njit(cache=True, nogil=True)
def _log_event(log, n, kind, t, z, a, b):
    """Row n of the event log (kind, t, z (8), a, b), if the log has it; returns n + 1."""
    if n < log.shape[0]:
        log[n, 0] = kind
        log[n, 1] = t
        for j in range(8):
            log[n, 2 + j] = z[j]
        log[n, 10] = a
        log[n, 11] = b
    return n + 1


@njit(cache=True, nogil=True)
def _foot_accel_y(z, C, U):
    """Vertical acceleration (J qdd + Jdot qd)_y of a free foot in mode U at z."""
    k = _deriv(z, C, U)[0]
    J = eom.foot_jacobian(z[2], z[3], C[:8])
    jd = eom.foot_jdot_qd(z[2], z[3], z[6], z[7], C[:8])
    return k[5] + J[6] * k[6] + J[7] * k[7] + jd[1]


@njit(cache=True, nogil=True)
def _simulate(C, y0, xd0, alpha, lam_action, h, log):
    """One apex-to-apex step: (code, y', xdot', diagnostics as DIAGNOSTICS' order).

    ``log`` (k, 12) receives the step's events (kind as EVENTS, t, z, a, b; a, b the impulse
    at a touchdown, the cause at a failure) while rows remain; k = 0: none kept."""
    nan = np.nan
    P = C[:8]
    l0, l1, l2, ks = C.l0, C.l1, C.l2, C.knee_sign
    unilateral = C.contact == 0.0
    coulomb = C.contact == 2.0  # the complete contact: stick, slide or separate
    mu, loaded = C.mu, C.load
    td_err, td_t, fric, imp, fmin = nan, nan, nan, nan, nan
    slid, peak, peak_ratio = 0.0, 0.0, nan
    contacts, torque, sat_t = 0, 0.0, 0.0
    if not y0 > l0:
        return INFEASIBLE, nan, nan, (nan, nan, nan, nan, nan, nan, 0.0, 0.0, nan, nan, nan,
                                      nan, nan, 0.0)
    p0, p1 = _ik(l0, 0.0, l1, l2, ks)  # the alpha = 0 pose
    r0, r1 = _ik(l0, alpha, l1, l2, ks)
    z = (0.0, y0, p0, p1, xd0, 0.0, 0.0, 0.0)
    phase, lam, ground = FLIGHT1, 1.0, 0.0
    bottom = False  # the base's ydot has reached 0 in stance: lam is latched
    from_bottom = False  # the current stance 2 began at the bottom event (ydot = 0 there)
    touched = False
    code, cause = -1, _NONE
    t, n_log = 0.0, 0
    U = _enter(z, C, FLIGHT1, 1.0, r0, r1, 0.0)
    k0, f, w, G0 = _eval(z, C, U)
    fa = f  # the contact force at the step's start
    t_phase = 0.0
    n_steps, grazes, switches = 0, 0, 0
    while code < 0:
        n_steps += 1
        if n_steps > MAX_STEPS:
            code, cause = FALL, _C_STALLED
            break
        hs = h
        z1, K = _rk_stages(z, k0, hs, C, U)
        k1, f, w, G1 = _eval(z1, C, U)
        # Position-like guards: a minimum inside the step (rate from < 0 to > 0) whose
        # interpolated value is <= 0; the step is retaken to end at that minimum.
        R0 = _rates(z, C, U)
        R1 = _rates(z1, C, U)
        th_dip = 2.0
        free_touch = U[0] == FLIGHT1 or U[0] == AIR1 or U[0] == AIR2
        for j in range(5):
            i = (G_PHASE, G_XDOT, G_GROUND, G_HIP, G_FLIP)[j]
            d0 = k0[4] if j == 1 else R0[j - 1 if j > 1 else 0]
            d1 = k1[4] if j == 1 else R1[j - 1 if j > 1 else 0]
            if j == 0 and not free_touch:
                continue
            if (d0 < 0.0 < d1 and not _crossed(i, G0[i]) and not _crossed(i, G1[i])):
                th_dip = min(th_dip, _dip(G0[i], d0, G1[i], d1, h))
        if th_dip < 1.0:
            hs = th_dip * h
            z1, K = _rk_stages(z, k0, hs, C, U)
            k1, f, w, G1 = _eval(z1, C, U)
        # Other guards crossed inside the step and back (checked at 1/2, 1/4 and 3/4 of it;
        # the force-based ones at 1/2 only): the step is retaken to end there.
        mid = False  # the midpoint of the step of size mid_step evaluated: f_h, G_h there
        mid_step, f_h, G_h = h, f, G1
        for j in range(3 if th_dip > 1.0 else 0):
            th = (0.5, 0.25, 0.75)[j]
            zm = _hermite(z, k0, z1, k1, h, th)
            if j == 0:
                km, fm, wm, Gm = _eval(zm, C, U)
                mid, mid_step, f_h, G_h = True, h, fm, Gm
            else:
                Gm = _state_guards(zm, C, U)
            double = False
            for i in range(_NG):
                if _crossed(i, Gm[i]) and not _crossed(i, G1[i]) and not _crossed(i, G0[i]):
                    double = True
            if double:
                hs = th * h
                mid = False
                z1, K = _rk_stages(z, k0, hs, C, U)
                k1, f, w, G1 = _eval(z1, C, U)
                break
        contact = U[0] == STANCE1 or U[0] == STANCE2 or U[0] == LIFTING
        # The contact's f_y (stance 2's liftoff, stance 1's unilateral detachment) and, under
        # the coulomb contact, its mode guard dipping to 0 and back inside the step, seen from
        # their midpoint values: the parabola through the three values dips below a quarter of
        # the smaller end's, so the interpolant's minimum is searched; if the guard is crossed
        # there (on the true step), the step is retaken to end at the earliest such minimum.
        if contact:
            if not mid:
                zm = _hermite(z, k0, z1, k1, hs, 0.5)
                km, f_h, wm, G_h = _eval(zm, C, U)
                mid, mid_step = True, hs
            Gm = G_h
            tg = 2.0
            for j in range(2 if coulomb else 1):
                i = (G_AUX if U[0] == STANCE1 else G_PHASE) if j == 0 else G_FRICTION
                tg = min(tg, _force_dip(z, k0, z1, k1, hs, G0[i], Gm[i], G1[i], C, U, i))
            if 0.0 < tg < 1.0:
                hs = tg * hs
                z1, K = _rk_stages(z, k0, hs, C, U)
                k1, f, w, G1 = _eval(z1, C, U)
        # With a friction limit: the loaded ratio's maximum inside the step above mu while
        # neither end slips is a slip crossed and back; the step is retaken to end where the
        # friction guard is smallest (inside the slip, not at its edge).
        if (contact and mu == mu and not coulomb and not _crossed(G_FRICTION, G0[G_FRICTION])
                and not _crossed(G_FRICTION, G1[G_FRICTION])):
            q, tq, _ = _ratio_max(z, k0, fa, z1, k1, f, hs, C, U, loaded,
                                  mu * (1.0 - 1e-2), f_h, mid and mid_step == hs)
            tg = 2.0
            if q > mu * (1.0 - 1e-2):  # within the interpolant's error of a slip, or past it
                tg = _guard_min(z, k0, z1, k1, hs, C, U, G_FRICTION)
                if 0.0 < tg < 1.0 and not _crossed(
                        G_FRICTION, _guard(_rk(z, k0, tg * hs, C, U), C, U, G_FRICTION)):
                    tg = 2.0  # the interpolant's slip is not the true step's
                if not 0.0 < tg < 1.0:  # borderline: search the true step near the maximum
                    tg = _true_guard_min(z, k0, hs, max(0.0, tq - 0.02), min(1.0, tq + 0.02),
                                         C, U, G_FRICTION)
            if 0.0 < tg < 1.0:
                hs = tg * hs
                z1, K = _rk_stages(z, k0, hs, C, U)
                k1, f, w, G1 = _eval(z1, C, U)
        first = -1
        s = hs
        ze = z1
        for i in range(_NG):
            if _crossed(i, G1[i]) and not _crossed(i, G0[i]):
                si, zi = _locate(z, k0, z1, k1, K, hs, G0[i], G1[i], C, U, i)
                if first < 0 or si < s:
                    first, s, ze = i, si, zi
        if first >= 0:
            z1 = ze
            k1, f, w, G1 = _eval(z1, C, U)
        # diagnostics over the step as taken, [0, s]
        if contact:
            q, _, fym = _ratio_max(z, k0, fa, z1, k1, f, s, C, U, loaded,
                                   fric if fric == fric else -1.0, f_h, mid and mid_step == s)
            if q >= 0.0 and not q <= fric:  # (fric NaN: no loaded node yet)
                fric = q
            if U[0] == STANCE1:  # before the bottom: where a bilateral contact pulls
                lo = min(fa[1], f[1], fym)
                fmin = lo if fmin != fmin else min(fmin, lo)
            if f[1] > peak:
                peak, peak_ratio = f[1], abs(f[0] / f[1])
        if contact and U[7] != 0.0:
            slid += abs(eom.foot(z1[0], z1[1], z1[2], z1[3], P)[0]
                        - eom.foot(z[0], z[1], z[2], z[3], P)[0])
        torque = max(torque, abs(w[0]), abs(w[1]))
        lim = C.tau
        if ((U[4] != 0.0 and (U[4] != 2.0 or abs(w[0]) >= lim))
                or (U[5] != 0.0 and (U[5] != 2.0 or abs(w[1]) >= lim))):
            sat_t += s
        t_phase += s
        t += s
        if slid > C.max_slide:  # a skid, not a step: it ends with the step that passed it
            code, cause, z = FALL, _C_LONG_SLIDE, z1
            break
        if first >= G_XDOT and not (coulomb and first == G_FRICTION):
            code, cause, z = _FAIL_CODE[first], _cause(first, z1, C, U), z1
            break
        if t_phase > MAX_PHASE_TIME:
            code, cause, z = FALL, _C_TIMEOUT, z1
            break
        z, k0, G0, fa = z1, k1, G1, f
        if first < 0:
            grazes = 0
            continue
        if first == G_SAT0 or first == G_SAT1:
            grazes = grazes + 1 if s < GRAZE_TIME else 0
            s0, s1 = U[4], U[5]  # enter saturation on the raw torque's side, or leave it
            if first == G_SAT0:
                s0 = 2.0 if grazes >= GRAZE_REPEATS else (
                    (1.0 if w[0] > 0.0 else -1.0) if s0 == 0.0 else 0.0)
            else:
                s1 = 2.0 if grazes >= GRAZE_REPEATS else (
                    (1.0 if w[1] > 0.0 else -1.0) if s1 == 0.0 else 0.0)
            U = (U[0], U[1], U[2], U[3], s0, s1, U[6], U[7])
            k0, f, w, G0 = _eval(z, C, U)
            # the new mode's switch starts at |w| = lim: its guard there is rounding (a few ulp
            # of lim, either sign), not a distance to the switch, so it starts at +0; the
            # location then bisects instead of probing the rounding right after the start
            if not G0[first] > 1e-12 * C.tau:
                G0 = _replace(G0, first, 1e-300)
            fa = f
            continue
        touch, detach, lift = False, False, False
        if first == G_FRICTION:  # coulomb: the foot starts or stops sliding
            switches = switches + 1 if s < GRAZE_TIME else 0
            if U[7] != 0.0:  # the slide stopped: the next mode starts from rest
                z = _at_rest(z, C)
            slip = _slip_event(z, C, U)
            if slip == NO_MODE or switches > MAX_SWITCHES:  # every mode is left at once
                code, cause = FALL, _C_PARADOX
                break
            if slip != SEPARATING:
                n_log = _log_event(log, n_log, 6.0, t, z, slip, 0.0)
                U = _with_slip(U, slip)
                k0, f, w, G0 = _eval(z, C, U)
                G0 = _replace(G0, G_FRICTION, max(G0[G_FRICTION], 1e-300))  # starts at 0
                fa = f
                continue
        t_phase, grazes = 0.0, 0
        ph = U[0]
        if ph == FLIGHT2:  # apex
            n_log = _log_event(log, n_log, 4.0, t, z, 0.0, 0.0)
            if not z[4] > 0.0:
                code, cause = REVERSAL, _C_REVERSAL
                break
            ape = max(abs(z[2] - p0), abs(z[3] - p1))
            are = max(abs(z[6]), abs(z[7]))
            unsettled = 1.0 if ape > APEX_TOLERANCE[0] or are > APEX_TOLERANCE[1] else 0.0
            return OK, z[1], z[4], (td_err, td_t, fric, peak_ratio, imp, fmin, slid,
                                    float(contacts), ape, are, unsettled, torque, sat_t, 0.0)
        leave = False  # lifting: the foot leaves the ground under the flight controller
        if ph == LIFTING:
            if first == G_AUX:  # the base stopped rising, the foot still on the ground
                code, cause = FALL, _C_NOFLIGHT
                break
            leave = True  # its f_y reached 0, or it separates where its slip ended
        elif first == G_FRICTION:  # separating where the slip ended
            if ph == STANCE2 and z[5] > 0.0:
                lift = True
            else:
                detach = True
        elif ph == FLIGHT1 or ph == AIR1 or ph == AIR2:
            if first == G_PHASE:
                touch = True
            else:  # air 1's G_AUX: the bottom, with the foot in the air
                n_log = _log_event(log, n_log, 2.0, t, z, 0.0, 0.0)
                phase, lam, bottom = AIR2, lam_action, True
        elif ph == STANCE1:
            if first == G_PHASE:  # the bottom
                n_log = _log_event(log, n_log, 2.0, t, z, 0.0, 0.0)
                phase, lam, bottom, from_bottom = STANCE2, lam_action, True, True
            else:  # G_AUX: f_y would turn negative
                detach = True
        elif not z[5] > 0.0 and (unilateral or coulomb):  # stance 2, f_y reached 0, base not rising
            detach = True
        else:
            lift = True
        # the transitions this event starts, until a phase that runs
        while True:
            if touch:
                touch = False
                contacts += 1
                if not touched:
                    fx, fy = eom.foot(z[0], z[1], z[2], z[3], P)
                    td_err, td_t = math.atan2(fx - z[0], z[1] - fy) - alpha, t
                if contacts > C.max_contacts:
                    code, cause = FALL, _C_CONTACTS
                    break
                if coulomb:
                    z, pi, ended = _coulomb_impact(z, C)
                else:
                    z, pi = _impact(z, C)
                n_log = _log_event(log, n_log, 0.0, t, z, pi[0], pi[1])
                ratio = abs(pi[0] / pi[1]) if pi[1] > 0.0 else np.inf
                imp = ratio if imp != imp else max(imp, ratio)
                if coulomb and ended == PARADOX:
                    code, cause = FALL, _C_PARADOX
                    break
                if unilateral and pi[1] < 0.0:
                    code, cause = FALL, _C_PULL
                    break
                if not coulomb and mu == mu and not abs(pi[0]) <= mu * pi[1]:
                    code, cause = FALL, _C_SLIP
                    break
                if not touched:  # the rest configuration 'touchdown'
                    r0, r1, touched = z[2], z[3], True
                if not bottom and not z[5] < 0.0:  # already moving up: the bottom is now
                    bottom, lam = True, lam_action
                    n_log = _log_event(log, n_log, 2.0, t, z, 0.0, 0.0)
                phase, from_bottom = (STANCE2 if bottom else STANCE1), False
            if lift:
                lift = False
                n_log = _log_event(log, n_log, 3.0, t, z, 0.0, 0.0)
                if not z[5] > 0.0:
                    code, cause = FALL, _C_NOFLIGHT
                    break
                phase, lam = FLIGHT2, 1.0
                ground = min(0.0, eom.foot(z[0], z[1], z[2], z[3], P)[1]) - FOOT_TOLERANCE
                U = _enter(z, C, FLIGHT2, 1.0, p0, p1, ground)
                if not _foot_accel_y(z, C, U) > 0.0:  # the flight torques push it back down
                    if not coulomb:
                        code, cause = FALL, _C_LIFTOFF
                        break
                    phase = LIFTING  # the ground holds it: stick or slide
                    U = _enter(z, C, LIFTING, 1.0, p0, p1, ground)
            elif leave:
                leave = False
                n_log = _log_event(log, n_log, 1.0, t, z, 0.0, 0.0)
                phase = FLIGHT2
                ground = min(0.0, eom.foot(z[0], z[1], z[2], z[3], P)[1]) - FOOT_TOLERANCE
                U = _enter(z, C, FLIGHT2, 1.0, p0, p1, ground)
            elif detach:
                detach = False
                n_log = _log_event(log, n_log, 1.0, t, z, 0.0, 0.0)
                phase = AIR2 if bottom else AIR1
                ground = min(0.0, eom.foot(z[0], z[1], z[2], z[3], P)[1]) - FOOT_TOLERANCE
                U = _enter(z, C, phase, lam, r0, r1, ground)
                if not coulomb and not _foot_accel_y(z, C, U) > 0.0:  # no consistent mode
                    code, cause = FALL, _C_INCONSISTENT
                    break
            else:
                U = _enter(z, C, phase, lam, r0, r1, ground)
            k0, f, w, G0 = _eval(z, C, U)
            if phase == STANCE1 or phase == STANCE2 or phase == LIFTING:
                separates = False  # the foot leaves the ground here
                if coulomb:
                    if abs(_contact_terms(z, C, U)[5]) <= SLIP_TOL:
                        z = _at_rest(z, C)
                    slip = _slip_of(z, C, U)
                    if slip == NO_MODE:
                        code, cause = FALL, _C_PARADOX
                        break
                    separates = slip == SEPARATING
                    if separates and phase == LIFTING:
                        leave = True
                        continue
                    if not separates:
                        if slip != 0.0:
                            n_log = _log_event(log, n_log, 6.0, t, z, slip, 0.0)
                        U = _with_slip(U, slip)
                        k0, f, w, G0 = _eval(z, C, U)
                        G0 = _replace(G0, G_FRICTION, max(G0[G_FRICTION], 1e-300))
                        i = G_AUX if phase == STANCE1 else G_PHASE  # f_y: >= 0, as chosen
                        G0 = _replace(G0, i, max(G0[i], 1e-300))
                elif unilateral:
                    separates = not f[1] > 0.0  # cannot stay pinned
                elif phase == STANCE2 and not G0[G_PHASE] > 0.0:  # no pull at the bottom
                    lift = True
                    continue
                if separates:
                    if phase == STANCE1 and not f[1] > 0.0:  # the pull the pinned foot needs
                        fmin = f[1] if fmin != fmin else min(fmin, f[1])
                    if phase == STANCE2 and z[5] > 0.0 and not from_bottom:
                        lift = True
                    else:
                        detach = True
                    continue
            break
        if code >= 0:
            break
        fa = f
        for i in range(G_XDOT, _NG):
            if _crossed(i, G0[i]):
                code, cause = _FAIL_CODE[i], _cause(i, z, C, U)
                break
        if code < 0 and not G0[G_PHASE] > 0.0:  # cannot happen (apex right at liftoff)
            code, cause = FALL, _C_NOFLIGHT
    n_log = _log_event(log, n_log, 5.0, t, z, float(cause), 0.0)
    return code, nan, nan, (td_err, td_t, fric, peak_ratio, imp, fmin, slid, float(contacts),
                            nan, nan, nan, torque, sat_t, float(cause))


@njit(cache=True, nogil=True)
def apex_map(C, pts, h, next_state, code, diag):
    """The kernel: every point (y, xdot, alpha, lambda) -> next apex, outcome, diagnostics."""
    log = np.empty((0, 12))
    for i in range(pts.shape[0]):
        c, y1, xd1, d = _simulate(C, pts[i, 0], pts[i, 1], pts[i, 2], pts[i, 3], h, log)
        code[i] = c
        next_state[i, 0] = y1
        next_state[i, 1] = xd1
        for j in range(len(d)):
            diag[i, j] = d[j]


@njit(cache=True, nogil=True)
def trace_step(C, pt, h, log):
    """One step with its events in ``log`` (rows left untouched: no more events)."""
    c, y1, xd1, d = _simulate(C, pt[0], pt[1], pt[2], pt[3], h, log)
    return c, d


@njit(cache=True, nogil=True)
def integrate_fixed(C, z0, phase, lam, r0, r1, slip, h, n, out_z, out_f):
    """n fixed steps of size h in one phase (slip: the foot's in stance), no events (torques
    clipped): states (n+1, 8) and forces (n+1, 2)."""
    z = (z0[0], z0[1], z0[2], z0[3], z0[4], z0[5], z0[6], z0[7])
    U = (float(phase), lam, r0, r1, 2.0, 2.0, 0.0, float(slip))
    for i in range(n + 1):
        k0, f, w = _deriv(z, C, U)
        for j in range(8):
            out_z[i, j] = z[j]
        out_f[i, 0] = f[0]
        out_f[i, 1] = f[1]
        if i < n:
            z = _rk(z, k0, h, C, U)

@njit(cache=True, nogil=True)
def _impact_arr(C, z0, out):
    z = (z0[0], z0[1], z0[2], z0[3], z0[4], z0[5], z0[6], z0[7])
    zp, p = _impact(z, C)
    for j in range(8):
        out[j] = zp[j]
    out[8] = p[0]
    out[9] = p[1]


@njit(cache=True, nogil=True)
def _coulomb_impact_arr(C, z0, out):
    z = (z0[0], z0[1], z0[2], z0[3], z0[4], z0[5], z0[6], z0[7])
    zp, p, mode = _coulomb_impact(z, C)
    for j in range(8):
        out[j] = zp[j]
    out[8] = p[0]
    out[9] = p[1]
    out[10] = mode


@njit(cache=True, nogil=True)
def _energy_arr(C, zs, out):
    for i in range(zs.shape[0]):
        z = zs[i]
        out[i] = eom.energy(z[1], z[2], z[3], z[4], z[5], z[6], z[7], C[:8])
