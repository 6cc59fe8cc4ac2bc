"""The planar rigid point contact with Coulomb friction, in the contact's own coordinates.

Index 0 is tangential (x), 1 normal (y). In a configuration with the contact Jacobian J and
mass matrix M, the contact's acceleration is a = a0 + W f, with a0 its acceleration without
contact force, W = J M^-1 J^T (symmetric positive definite: w00, w01, w11) and f = (f_t, f_n)
the ground's force on the foot; an impulse P changes its velocity by W P.

**Stance** (the foot on the ground, normal velocity 0; :func:`contact_force`). A mode is
consistent when the normal complementarity f_n >= 0, a_n >= 0, f_n a_n = 0 holds with
Coulomb's law:

* separate: f = 0, a_n >= 0;
* stick (slip velocity 0): a = 0, f = -W^-1 a0, |f_t| <= mu f_n;
* slide in direction s (the slip velocity's sign, or the sign its acceleration takes when it
  starts from 0): f_t = -s mu f_n, a_n = 0, so f_n = -a0_n / (w11 - s mu w01).

While sliding (v_t != 0) the mode is separate or slide; from v_t = 0, separate, stick, or a
slide that starts in its own direction (s a_t > 0). For one point contact with W positive
definite and mu |w01| < w11, exactly one mode is consistent; otherwise (Painleve's cases) none
may be (``PARADOX``) or several (the first of stick, slide, separate is taken, flagged).

**Impact** (plastic in the normal direction; :func:`impact`): Routh's graphical method, in
closed form along the normal impulse p. The foot slides in the direction s of its tangential
velocity, dP_t = -s mu dp, until either its normal velocity reaches 0 (the end of the
compression: plastic, no restitution) or its slip stops; then it sticks if the impulse that
keeps v_t = 0, dP_t / dp = -w01 / w00, lies within the cone, else it slides back
(s = sign(w01)) to the end. Kinetic energy never increases: dT = P . (v^- + v^+) / 2 <= 0.
References: E. J. Routh, *Dynamics of a System of Rigid Bodies* (1905), §§ 180-183;
W. J. Stronge, *Impact Mechanics* (2000), ch. 4 (the same in his energetic terms for e = 0).
"""

from __future__ import annotations

import math

from numba import njit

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
def impact(v_t: float, v_n: float, w00: float, w01: float, w11: float, mu: float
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
