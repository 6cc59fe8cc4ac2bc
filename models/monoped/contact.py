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

The compiled functions live in :mod:`models.monoped.kernel` (numba's on-disk cache is keyed by
one file); the kernel's ``contact = "coulomb"`` reading uses them, and this module names them.
"""

from __future__ import annotations

from models.monoped.kernel import (
    MODES,
    PARADOX,
    SEPARATE,
    SLIDE_BACK,
    SLIDE_FORWARD,
    STICK,
    contact_force,
)
from models.monoped.kernel import frictional_impact as impact

__all__ = ["MODES", "PARADOX", "SEPARATE", "SLIDE_BACK", "SLIDE_FORWARD", "STICK",
           "contact_force", "impact"]
