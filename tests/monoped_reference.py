"""Independent reference for one apex-to-apex step of the planar monoped (tests only).

Written from the model's rules (README "The monoped"), not from the kernel: each phase is
integrated with ``scipy.integrate.solve_ivp`` (DOP853, rtol = atol = 1e-12) with terminal
event functions, the equations of motion are solved with ``numpy.linalg`` from the
generated mechanics (M, h, J, Jdot qd), the contact force from the KKT system

    [[M, -J^T], [J, 0]] [qdd; f] = [B^T tau - h; -Jdot qd],

and the impact from M (qd+ - qd-) = J^T p with J qd+ = 0. Torque saturation is a clip (the
step-size control resolves its kinks). Slow (about a second per step).

:class:`Step` is the no-slip readings (``contact = "unilateral"``, ``"bilateral_until_bottom"``);
:class:`CoulombStep` the complete contact (``contact = "coulomb"``, the default), written from
README "The monoped" and ``models/monoped/contact.py``'s docstring: the mode (stick, slide,
separate) from the point contact's complementarity conditions, Routh's frictional impact, the
lifting phase and the slide limit. ``Step(params)`` of a coulomb reading runs a CoulombStep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from models import monoped as mp
from models.base import FALL, INFEASIBLE, OK, REVERSAL
from models.monoped import eom

RTOL = ATOL = 1e-12
FLIGHT1, STANCE1, STANCE2, FLIGHT2, AIR1, AIR2 = "flight1", "stance1", "stance2", "flight2", \
    "air1", "air2"
CONTACT = (STANCE1, STANCE2)
STANCE_REGIME = (STANCE1, STANCE2, AIR1, AIR2)  # between the first touchdown and liftoff
FAILURES = ("reversal", "body_ground", "knee_ground", "hip_low", "knee_flip", "slip",
            "long_slide")


@dataclass
class Result:
    outcome: int
    next_state: tuple[float, float] = (math.nan, math.nan)
    cause: str = ""
    events: list[tuple[str, float, np.ndarray]] = field(default_factory=list)  # (what, t, z)
    impulses: list[np.ndarray] = field(default_factory=list)
    touchdown_angle_error: float = math.nan
    max_friction_ratio: float = 0.0  # loaded |f_x / f_y| of the pinned foot
    max_impulse_ratio: float = 0.0  # |p_x / p_y| of the touchdown impulses
    min_normal_force: float = math.inf  # of the pinned foot before the bottom
    contacts: int = 0
    apex_pose_error: float = math.nan
    apex_rate_error: float = math.nan
    slide_distance: float = 0.0  # coulomb: how far the foot slid on the ground
    # coulomb: the step's events as models.monoped.trace lists them (dicts: kind, t, z, and
    # impulse / slip / cause)
    log: list[dict] = field(default_factory=list)


class Step:
    """One step of ``params`` from apex (y, xdot) with action (alpha [rad], lambda)."""

    def __init__(self, params: mp.Params):
        self.p = params
        self.P = mp.mechanics(params)
        self.ks = -1.0 if params.knee == "forward" else 1.0
        self.lim = params.torque_limit
        self.weight = params.gravity * (params.base_mass + params.thigh_mass
                                        + params.shank_mass)

    # mechanics ------------------------------------------------------------------------------
    def M(self, z):
        return mp.mass_matrix(self.p, z[2], z[3])

    def h(self, z):
        return np.array(eom.bias(z[2], z[3], z[6], z[7], self.P))

    def J(self, z):
        return mp.foot_jacobian(self.p, z[2], z[3])

    def foot(self, z):
        return np.array(eom.foot(z[0], z[1], z[2], z[3], self.P))

    def ik(self, L, alpha):
        return mp.inverse_kinematics(self.p, L, alpha)

    # controllers ----------------------------------------------------------------------------
    def raw_torque(self, z, phase, lam, rest):
        th = z[2:4]
        thd = z[6:8]
        p = self.p
        kp = np.array([p.hip_kp, p.knee_kp])
        kd = np.array([p.hip_kd, p.knee_kd])
        if phase in (FLIGHT1, FLIGHT2):
            u = kp * (np.asarray(rest) - th) - kd * thd
            if p.flight_control == "pd":
                return u
            # computed torque: joint accelerations u with the base free (f = 0)
            M, h = self.M(z), self.h(z)
            b = -np.linalg.solve(M[:2, :2], h[:2] + M[:2, 2:] @ u)
            return M[2:, :2] @ b + M[2:, 2:] @ u + h[2:]
        kv, k11, k22, kij = p.stiffness
        d = self.foot(z) - z[:2]
        leg = math.hypot(*d)
        fv = -kv * (leg - p.rest_length) * d / leg
        r = rest if p.rest == "touchdown" else self.ik(p.rest_length, math.atan2(d[0], -d[1]))
        dth = th - np.asarray(r)
        K = np.array([[k11, kij], [kij, k22]])
        return lam * (self.J(z)[:, 2:].T @ fv - K @ dth)

    def torque(self, z, phase, lam, rest):
        return np.clip(self.raw_torque(z, phase, lam, rest), -self.lim, self.lim)

    def accel(self, z, phase, lam, rest):
        """(qdd (4), f (2)) in this phase ("pinned_<flight phase>": that phase's torques with
        the foot pinned)."""
        pinned = phase.startswith("pinned_")
        phase = phase.removeprefix("pinned_")
        M, h = self.M(z), self.h(z)
        rhs = np.concatenate([[0.0, 0.0], self.torque(z, phase, lam, rest)]) - h
        if phase not in CONTACT and not pinned:
            return np.linalg.solve(M, rhs), np.zeros(2)
        J = self.J(z)
        jd = np.array(eom.foot_jdot_qd(z[2], z[3], z[6], z[7], self.P))
        A = np.zeros((6, 6))
        A[:4, :4], A[:4, 4:], A[4:, :4] = M, -J.T, J
        sol = np.linalg.solve(A, np.concatenate([rhs, -jd]))
        return sol[:4], sol[4:]

    def contact_accel(self, z, torque_phase, lam, rest, slip=0, mu=math.inf):
        """(qdd (4), f (2)) with the foot on the ground under the torques of ``torque_phase``
        (a stance phase's, or a flight phase's: the flight controller holding it down): pinned
        (slip 0, the KKT system above), or sliding along ``slip`` with f = (-slip mu, 1) f_n and
        only its normal acceleration held at 0:

            [[M, -J^T d], [J_y, 0]] [qdd; f_n] = [B^T tau - h; -(Jdot qd)_y]."""
        if slip == 0:
            return self.accel(z, STANCE1 if torque_phase not in (FLIGHT1, FLIGHT2)
                              else "pinned_" + torque_phase, lam, rest)
        M, h = self.M(z), self.h(z)
        rhs = np.concatenate([[0.0, 0.0], self.torque(z, torque_phase, lam, rest)]) - h
        J = self.J(z)
        jd = np.array(eom.foot_jdot_qd(z[2], z[3], z[6], z[7], self.P))
        d = np.array([-slip * mu, 1.0])
        A = np.zeros((5, 5))
        A[:4, :4], A[:4, 4], A[4, :4] = M, -(J.T @ d), J[1]
        sol = np.linalg.solve(A, np.concatenate([rhs, [-jd[1]]]))
        return sol[:4], d * sol[4]

    def foot_accel(self, z, phase, lam, rest):
        """Vertical acceleration of the (free) foot, (J qdd + Jdot qd)_y."""
        qdd, _ = self.accel(z, phase, lam, rest)
        jd = np.array(eom.foot_jdot_qd(z[2], z[3], z[6], z[7], self.P))
        return (self.J(z) @ qdd + jd)[1]

    def impact(self, z):
        M, J = self.M(z), self.J(z)
        W = J @ np.linalg.solve(M, J.T)
        p = -np.linalg.solve(W, J @ z[4:])
        zp = z.copy()
        zp[4:] = z[4:] + np.linalg.solve(M, J.T @ p)
        return zp, p

    # one phase ------------------------------------------------------------------------------
    def run_phase(self, z0, phase, lam, rest, events, t0, acc=None, t_stop=None):
        """Integrate until the first terminal event: (name, t, z, sol). A failure guard
        (direction -1, a name other than the phase's own events) already crossed at the start
        ends the phase at once. ``acc(z) -> qdd`` replaces the phase's accelerations (the
        coulomb contact's modes), ``t_stop`` the phase's time limit t0 + MAX_PHASE_TIME."""
        for name, (fn, _direction) in events.items():
            if name in FAILURES and fn(z0) < 0.0:
                return name, t0, np.asarray(z0, float), None
        if acc is None:
            def acc(z):
                return self.accel(z, phase, lam, rest)[0]

        def rhs(t, z):
            return np.concatenate([z[4:], acc(z)])

        named = list(events.items())
        funcs = []
        for _, (fn, direction) in named:
            def ev(t, z, fn=fn):
                return fn(z)
            ev.terminal, ev.direction = True, direction
            funcs.append(ev)
        t_stop = t0 + mp.MAX_PHASE_TIME if t_stop is None else t_stop
        sol = solve_ivp(rhs, (t0, t_stop), np.asarray(z0, float),
                        method="DOP853", rtol=RTOL, atol=ATOL, events=funcs,
                        dense_output=True)
        if sol.status == -1:
            raise RuntimeError(sol.message)
        hit = [(te[0], i) for i, te in enumerate(sol.t_events) if len(te)]
        t_end = min(hit)[0] if hit else sol.t[-1]
        # solve_ivp sees a crossing only as a sign change between its own steps: a guard that
        # dips below 0 and back within one (a knee grazing the ground, a slip at the load
        # threshold, a nanometre bounce) is searched at the local minima of dense samples
        for j, (_, (fn, direction)) in enumerate(named):
            if direction != -1 or not fn(z0) > 0.0:
                continue
            te = self._dip(sol, fn, t0, t_end)
            if te is not None and te < t_end:
                hit, t_end = [(te, j)], te
        if not hit:
            return "timeout", sol.t[-1], sol.y[:, -1], sol
        te, i = min(hit)
        self.segments.append((phase, lam, rest, sol, t0, te))
        return named[i][0], te, sol.sol(te) if te != sol.t[-1] else sol.y[:, -1], sol

    @staticmethod
    def _dip(sol, fn, ta, tb, n=400):
        """The first time in (ta, tb) at which fn(sol(t)) < 0, from the local minima of n
        samples refined by a bounded minimization, then a root bracket; None if none."""
        ts = np.linspace(ta, tb, n)
        g = np.array([fn(sol.sol(t)) for t in ts])
        neg = np.flatnonzero(g[:-1] < 0.0)
        if neg.size and neg[0] > 0:
            k = neg[0]
            return brentq(lambda t: fn(sol.sol(t)), ts[k - 1], ts[k], xtol=1e-15)
        for k in range(1, n - 1):
            if not (g[k] <= g[k - 1] and g[k] <= g[k + 1]):
                continue
            opt = minimize_scalar(lambda t: fn(sol.sol(t)), bounds=(ts[k - 1], ts[k + 1]),
                                  method="bounded", options={"xatol": 1e-13})
            if opt.fun < 0.0:
                return brentq(lambda t: fn(sol.sol(t)), ts[k - 1], opt.x, xtol=1e-15)
        return None

    # the step -------------------------------------------------------------------------------
    def __call__(self, y, xdot, alpha, lam_action) -> Result:
        if self.p.contact == "coulomb":
            return CoulombStep(self.p)(y, xdot, alpha, lam_action)
        p = self.p
        self.segments = []
        if not y > p.rest_length:
            return Result(INFEASIBLE)
        pose0 = self.ik(p.rest_length, 0.0)
        z = np.array([0.0, y, *pose0, xdot, 0.0, 0.0, 0.0])
        res = Result(OK)
        unilateral = p.contact == "unilateral"
        mu = p.friction_mu
        loaded = p.friction_load * self.weight

        def fy(phase, lam, rest):
            return lambda z: self.accel(z, phase, lam, rest)[1][1]

        def fail(code, cause, t, z):
            res.outcome, res.cause = code, cause
            res.events.append((cause, t, z))
            return res

        def stance_events(phase, lam, rest, foot0):
            ev = {"reversal": (lambda z: z[4], -1),
                  "knee_ground": (lambda z: eom.knee(z[0], z[1], z[2], self.P)[1], -1),
                  "hip_low": (lambda z: z[1] - p.hip_fail_height, -1),
                  "knee_flip": (lambda z: self.ks * z[3], -1)}
            if phase in CONTACT:
                f = fy(phase, lam, rest)
                if mu is not None:
                    def slip(z):
                        fx, fyv = self.accel(z, phase, lam, rest)[1]
                        return max(loaded - fyv, mu * fyv - abs(fx))
                    ev["slip"] = (slip, -1)
                if phase == STANCE1:
                    ev["bottom"] = (lambda z: z[5], 1)
                    if unilateral:
                        ev["detach"] = (f, -1)
                else:
                    ev["liftoff"] = (f, -1)
            else:
                ev["touchdown"] = (lambda z: self.foot(z)[1] - foot0, -1)
                if phase == AIR1:
                    ev["bottom"] = (lambda z: z[5], 1)
            return ev

        # flight 1
        r = self.ik(p.rest_length, alpha)
        t = 0.0
        what, t, z, _ = self.run_phase(z, FLIGHT1, 1.0, r, {
            "touchdown": (lambda z: self.foot(z)[1], -1), "reversal": (lambda z: z[4], -1),
            "body_ground": (lambda z: z[1], -1)}, t)
        if what == "timeout":
            return fail(FALL, "timeout", t, z)
        if what != "touchdown":
            return fail(REVERSAL if what == "reversal" else FALL, what, t, z)
        f = self.foot(z)
        res.touchdown_angle_error = math.atan2(f[0] - z[0], z[1] - f[1]) - alpha
        rest, lam, bottom = None, 1.0, False
        while True:  # touchdown at z
            res.contacts += 1
            res.events.append(("touchdown", t, z))
            if res.contacts > p.max_contacts:
                return fail(FALL, "max_contacts", t, z)
            z, imp = self.impact(z)
            res.impulses.append(imp)
            res.max_impulse_ratio = max(res.max_impulse_ratio,
                                        abs(imp[0] / imp[1]) if imp[1] > 0.0 else math.inf)
            if unilateral and imp[1] < 0.0:
                return fail(FALL, "pulling_impulse", t, z)
            if mu is not None and not abs(imp[0]) <= mu * imp[1]:
                return fail(FALL, "slip", t, z)
            if rest is None:
                rest = (z[2], z[3])
            if not bottom and not z[5] < 0.0:
                bottom, lam = True, lam_action
            phase = STANCE2 if bottom else STANCE1
            from_bottom = False  # at the bottom event ydot = 0: not rising
            while True:  # contact phases until detach / liftoff
                f = self.accel(z, phase, lam, rest)[1]
                if unilateral and f[1] < 0.0:  # cannot stay pinned
                    if phase == STANCE1:  # the pull that makes it leave
                        res.min_normal_force = min(res.min_normal_force, f[1])
                    lift = phase == STANCE2 and z[5] > 0.0 and not from_bottom
                    break
                if phase == STANCE2 and not unilateral and not f[1] > 0.0:
                    lift = True  # the bilateral reading lifts off at the bottom
                    break
                what, t1, z1, sol = self.run_phase(
                    z, phase, lam, rest, stance_events(phase, lam, rest, 0.0), t)
                self._contact_diagnostics(res, phase, lam, rest, loaded)
                t, z = t1, z1
                if what == "timeout":
                    return fail(FALL, "timeout", t, z)
                if what in ("reversal", "knee_ground", "hip_low", "knee_flip", "slip"):
                    code = {"reversal": REVERSAL, "knee_flip": mp.KNEE_FLIP}.get(what, FALL)
                    return fail(code, what, t, z)
                if what == "bottom":
                    res.events.append(("bottom", t, z))
                    phase, lam, bottom, from_bottom = STANCE2, lam_action, True, True
                    continue
                lift = what == "liftoff" and (z[5] > 0.0 or not unilateral)
                break
            if lift:
                res.events.append(("liftoff", t, z))
                if not z[5] > 0.0:
                    return fail(FALL, "no_flight", t, z)
                if not self.foot_accel(z, FLIGHT2, 1.0, pose0) > 0.0:
                    return fail(FALL, "liftoff_blocked", t, z)
                break  # to flight 2
            # detached: the leg moves freely under the stance controller
            res.events.append(("detach", t, z))
            if not self.foot_accel(z, AIR2 if bottom else AIR1, lam, rest) > 0.0:
                return fail(FALL, "contact_inconsistent", t, z)
            foot0 = min(0.0, self.foot(z)[1]) - mp.FOOT_TOLERANCE
            air = AIR2 if bottom else AIR1
            while True:
                what, t, z, _ = self.run_phase(z, air, lam, rest,
                                               stance_events(air, lam, rest, foot0), t)
                if what == "bottom":
                    res.events.append(("bottom", t, z))
                    air, lam, bottom = AIR2, lam_action, True
                    continue
                break
            if what == "timeout":
                return fail(FALL, "timeout", t, z)
            if what != "touchdown":
                code = {"reversal": REVERSAL, "knee_flip": mp.KNEE_FLIP}.get(what, FALL)
                return fail(code, what, t, z)
        # flight 2
        ground = min(0.0, self.foot(z)[1]) - mp.FOOT_TOLERANCE
        what, t, z, _ = self.run_phase(z, FLIGHT2, 1.0, pose0, {
            "apex": (lambda z: z[5], -1), "reversal": (lambda z: z[4], -1),
            "body_ground": (lambda z: z[1], -1),
            "foot_ground": (lambda z: self.foot(z)[1] - ground, -1)}, t)
        if what == "timeout":
            return fail(FALL, "timeout", t, z)
        if what != "apex":
            return fail(REVERSAL if what == "reversal" else FALL, what, t, z)
        res.events.append(("apex", t, z))
        if not z[4] > 0.0:
            return fail(REVERSAL, "reversal", t, z)
        return _at_apex(res, z, pose0)

    def _contact_diagnostics(self, res, phase, lam, rest, loaded):
        """Loaded |f_x / f_y| maximum and f_y minimum over the last contact segments."""
        for ph, lm, rs, sol, ta, tb in self.segments:
            if ph != phase or tb <= ta:
                continue
            ts = np.linspace(ta, tb, 200)
            if ph == STANCE1:  # before the bottom, where a bilateral contact pulls
                fs = np.array([self.accel(sol.sol(t), ph, lm, rs)[1] for t in ts])
                res.min_normal_force = min(res.min_normal_force, fs[:, 1].min())

            def neg_ratio(t, sol=sol, ph=ph, lm=lm, rs=rs):
                fx, fyv = self.accel(sol.sol(t), ph, lm, rs)[1]
                return -abs(fx / fyv) if fyv >= loaded else 0.0

            vals = np.array([neg_ratio(t) for t in ts])
            i = int(np.argmin(vals))
            if vals[i] < 0.0:
                lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
                opt = minimize_scalar(neg_ratio, bounds=(lo, hi), method="bounded",
                                      options={"xatol": 1e-12})
                res.max_friction_ratio = max(res.max_friction_ratio, -vals[i], -opt.fun)
            # where f_y crosses the load threshold the ratio may be largest (f_x stays finite)

            def excess(t, sol=sol, ph=ph, lm=lm, rs=rs):
                return self.accel(sol.sol(t), ph, lm, rs)[1][1] - loaded

            ex = np.array([excess(t) for t in ts])
            for k in np.flatnonzero((ex[:-1] >= 0.0) != (ex[1:] >= 0.0)):
                te = brentq(excess, ts[k], ts[k + 1], xtol=1e-14)
                for t in (te - 1e-12, te, te + 1e-12):
                    res.max_friction_ratio = max(res.max_friction_ratio, -neg_ratio(t))
        self.segments = []


# ---------------------------------------------------------------------------------------------
# The complete contact (contact = "coulomb"), from models/monoped/contact.py's docstring and the
# README's rules: the foot sticks, slides or separates, whichever mode of the planar point
# contact's complementarity problem is consistent; impacts by Routh's process.

LIFTING = "lifting"  # after liftoff: the flight controller's torques, the foot still held
STICK, SEPARATE, PARADOX = 0, "separate", "paradox"  # modes: STICK, +1 / -1 (sliding), these
SLIP_TOL = 1e-9  # m/s: a slip velocity at most this is rest (the mode is chosen from rest)
SWITCH_TIME, MAX_SWITCHES = 1e-12, 8  # more mode switches in a row, each this soon: a paradox


def _xdot(z):
    """The reversal guard, xdot < 0 beyond rounding: a step from xdot = 0 with alpha = 0 (the
    grid's lowest speed) keeps xdot = 0 in flight 1 up to xddot ~ 1e-17 of the linear solves."""
    return z[4] + 1e-12


class CoulombStep(Step):
    """One step of ``params`` (``contact = "coulomb"``) from apex (y, xdot) with action
    (alpha [rad], lambda).

    In contact (the foot's normal velocity 0) the foot's acceleration is a = a0 + W f, a0 its
    acceleration with f = 0 under the phase's torques, W = J M^-1 J^T, f = (f_t, f_n). The
    mode is chosen at every touchdown, phase change (the bottom, the liftoff) and mode switch
    (:meth:`choose`) and held by the KKT systems of :meth:`Step.contact_accel` (pinned, or
    sliding with f = (-s mu, 1) f_n); its guards, located by solve_ivp's event finder:

    * stick: mu f_n - |f_t| crossing 0, where the foot starts sliding against the force that
      held it (at the cone's edge the stick's force is the slide's, its tangential
      acceleration 0: the slide's direction is -sign f_t);
    * slide s: s v_t crossing 0 (the slip stops: the mode is chosen from rest), f_n crossing 0
      (the foot separates), the step's slide reaching ``max_slide`` (``long_slide``);

    and the phases' own: the bottom (ydot = 0 upward, stance 1), the base's ydot reaching 0
    while lifting (``no_flight``), and the stance failures. A separation in stance 2 with the
    base rising (not at the bottom event itself) is the liftoff: the flight controller's torques
    act from there (:data:`LIFTING`), the foot on the ground in the mode they make consistent,
    until it separates (flight 2); any other separation is a detachment, the leg moving under
    the stance torques until the foot touches down again (a new impact) at the height where it
    left, less FOOT_TOLERANCE.
    """

    def __init__(self, params: mp.Params):
        super().__init__(params)
        assert params.contact == "coulomb" and params.friction_mu is not None
        self.mu = float(params.friction_mu)
        self.max_slide = math.inf if params.max_slide is None else float(params.max_slide)
        self.pose0 = tuple(float(v) for v in self.ik(params.rest_length, 0.0))

    # the contact in its own coordinates (0 tangential, 1 normal) ------------------------------
    def slip_velocity(self, z):
        return float(self.J(z)[0] @ z[4:])

    def free_terms(self, z, torques, lam, rest):
        """(a0, W): the foot's acceleration without contact force under the torques of phase
        ``torques``, and J M^-1 J^T."""
        M, J = self.M(z), self.J(z)
        rhs = np.concatenate([[0.0, 0.0], self.torque(z, torques, lam, rest)]) - self.h(z)
        jd = np.array(eom.foot_jdot_qd(z[2], z[3], z[6], z[7], self.P))
        return J @ np.linalg.solve(M, rhs) + jd, J @ np.linalg.solve(M, J.T)

    def choose(self, z, torques, lam, rest, leaving=0):
        """The consistent mode at z (the foot on the ground, normal velocity 0): STICK, +1 / -1
        (sliding forward / back), SEPARATE or PARADOX (none). Sliding (|v_t| > SLIP_TOL): the
        slide along v_t (f_n = -a0_n / (w11 - s mu w01) >= 0) or separation (a0_n >= 0). From
        rest: stick (f = -W^-1 a0, f_n >= 0, |f_t| <= mu f_n), a slide that starts in its own
        direction (f_n >= 0, s a_t > 0), separation; the first that holds. ``leaving`` (-sign f_t
        at a stick's cone edge): that slide, or separation."""
        a0, W = self.free_terms(z, torques, lam, rest)
        mu = self.mu

        def slide_fn(s):
            den = W[1, 1] - s * mu * W[0, 1]
            return -a0[1] / den if den > 0.0 else -math.inf

        v_t = self.slip_velocity(z)
        if leaving or abs(v_t) > SLIP_TOL:
            s = leaving or (1 if v_t > 0.0 else -1)
            if slide_fn(s) >= 0.0:
                return s
            return SEPARATE if a0[1] >= 0.0 else PARADOX
        f = -np.linalg.solve(W, a0)
        if f[1] >= 0.0 and abs(f[0]) <= mu * f[1]:
            return STICK
        for s in (1, -1):
            fn = slide_fn(s)
            if fn >= 0.0 and s * (a0[0] + (W[0, 1] - s * mu * W[0, 0]) * fn) > 0.0:
                return s
        return SEPARATE if a0[1] >= 0.0 else PARADOX

    def frictional_impact(self, z):
        """Routh's process for a plastic impact (e = 0), piecewise linear in the normal impulse
        p: the contact's velocity changes by W dP; sliding along s, dP = (-s mu, 1) dp; at rest,
        the sticking impulse dP = (-w01 / w00, 1) dp if it lies in the cone, else a slide in
        the direction the normal impulse drives, s = sign(w01); until the normal velocity is 0.
        (z+, P), or (z, None) where the normal velocity cannot be brought to 0; the process's
        segments in ``self.impact_path`` ("stick", or the slip +1 / -1 of a slide)."""
        M, J = self.M(z), self.J(z)
        W = J @ np.linalg.solve(M, J.T)
        v = J @ z[4:]
        P = np.zeros(2)
        mu = self.mu
        s = 0 if abs(v[0]) <= SLIP_TOL else (1 if v[0] > 0.0 else -1)
        self.impact_path = path = []
        for _ in range(4):
            if s == 0:
                k = -W[0, 1] / W[0, 0]
                if abs(k) <= mu:  # it sticks to the end of the compression
                    d = np.array([k, 1.0])
                    P = P + (-v[1] / (W @ d)[1]) * d
                    path.append("stick")
                    break
                s = 1 if W[0, 1] > 0.0 else -1
            path.append(s)
            d = np.array([-s * mu, 1.0])
            dv = W @ d
            if not dv[1] > 0.0:
                return z, None
            p_end = -v[1] / dv[1]
            p_stop = -v[0] / dv[0] if s * dv[0] < 0.0 else math.inf
            if p_end <= p_stop:
                P = P + p_end * d
                break
            P, v = P + p_stop * d, v + p_stop * dv
            v[0], s = 0.0, 0
        zp = np.array(z, float)
        zp[4:] = z[4:] + np.linalg.solve(M, J.T @ P)
        return zp, P

    def at_rest(self, z):
        """z with the slip velocity removed by the smallest tangential impulse (a slide's stop
        is located at a slip within rest, SLIP_TOL / 2)."""
        M, j = self.M(z), self.J(z)[0]
        u = np.linalg.solve(M, j)
        zr = np.array(z, float)
        zr[4:] = z[4:] - u * (j @ z[4:]) / (j @ u)
        return zr

    # one contact phase in one mode ------------------------------------------------------------
    def contact_phase(self, z, t, torques, lam, rest, slip, extra, t_stop, slid):
        """Integrate the foot on the ground in mode ``slip`` until an event: (what, t, z, the
        step's slide distance so far)."""
        mu, cache = self.mu, {}

        def forces(z):
            key = z.tobytes()
            out = cache.get(key)
            if out is None:
                if len(cache) > 512:
                    cache.clear()
                out = cache[key] = self.contact_accel(z, torques, lam, rest, slip, mu)
            return out

        ev = self.stance_failures()
        ev.update(extra)
        x0 = self.foot(z)[0]
        if slip == STICK:
            ev["cone"] = (lambda z: mu * forces(z)[1][1] - abs(forces(z)[1][0]), -1)
        else:
            # the slip back within rest (a rounding-sized slip of the other sign at the start
            # of a slide from rest is not its stop)
            ev["stop"] = (lambda z: slip * self.slip_velocity(z) + 0.5 * SLIP_TOL, -1)
            ev["separate"] = (lambda z: forces(z)[1][1], -1)
            if math.isfinite(self.max_slide):
                budget = self.max_slide - slid
                ev["long_slide"] = (lambda z: budget - abs(self.foot(z)[0] - x0), -1)
        what, t1, z1, _ = self.run_phase(z, None, lam, rest, ev, t,
                                         acc=lambda z: forces(z)[0], t_stop=t_stop)
        if slip != STICK:
            slid += abs(self.foot(z1)[0] - x0)
        return what, t1, np.asarray(z1, float), slid

    def stance_failures(self):
        p = self.p
        return {"reversal": (_xdot, -1),
                "knee_ground": (lambda z: eom.knee(z[0], z[1], z[2], self.P)[1], -1),
                "hip_low": (lambda z: z[1] - p.hip_fail_height, -1),
                "knee_flip": (lambda z: self.ks * z[3], -1)}

    # the step -------------------------------------------------------------------------------
    def __call__(self, y, xdot, alpha, lam_action) -> Result:
        p = self.p
        self.segments = []
        if not y > p.rest_length:
            return Result(INFEASIBLE)
        pose0 = self.pose0
        z = np.array([0.0, y, *pose0, xdot, 0.0, 0.0, 0.0])
        res = Result(OK)

        def event(kind, t, z, **extra):
            res.events.append((kind, t, z))
            res.log.append({"kind": kind, "t": t, "z": z, **extra})

        def fail(code, cause, t, z):
            res.outcome, res.cause = code, cause
            res.events.append((cause, t, z))
            res.log.append({"kind": "failure", "t": t, "z": z, "cause": cause})
            return res

        def fail_as(what, t, z):
            if what == "timeout":
                return fail(FALL, "timeout", t, z)
            return fail({"reversal": REVERSAL, "knee_flip": mp.KNEE_FLIP}.get(what, FALL),
                        what, t, z)

        def hold(z, t, torques, lam, rest, slip, extra):
            """The foot on the ground from mode ``slip`` until it separates: (why, t, z), why
            "separate", an ``extra`` event ("bottom", "no_flight") or ``res`` (failed)."""
            nonlocal slid, mode
            switches, t_phase = 0, t
            while True:
                if slip == PARADOX:
                    return fail(FALL, "contact_paradox", t, z), t, z
                if slip == SEPARATE:
                    return "separate", t, z
                if slip != mode:
                    event("slip", t, z, slip=slip)
                mode = slip
                what, t1, z1, slid = self.contact_phase(
                    z, t, torques, lam, rest, slip, extra, t_phase + mp.MAX_PHASE_TIME, slid)
                res.slide_distance = slid
                switches = switches + 1 if t1 - t < SWITCH_TIME else 0
                t, z = t1, z1
                if what in extra:
                    return what, t, z
                if what not in ("cone", "stop", "separate"):
                    return fail_as(what, t, z), t, z
                if switches > MAX_SWITCHES:
                    return fail(FALL, "contact_paradox", t, z), t, z
                if what == "cone":
                    f_t = self.contact_accel(z, torques, lam, rest, STICK)[1][0]
                    slip = self.choose(z, torques, lam, rest, leaving=-1 if f_t > 0 else 1)
                elif what == "stop":
                    z = self.at_rest(z)
                    slip = self.choose(z, torques, lam, rest)
                else:
                    slip = SEPARATE

        # flight 1
        r = self.ik(p.rest_length, alpha)
        what, t, z, _ = self.run_phase(z, FLIGHT1, 1.0, r, {
            "touchdown": (lambda z: self.foot(z)[1], -1), "reversal": (_xdot, -1),
            "body_ground": (lambda z: z[1], -1)}, 0.0)
        if what != "touchdown":
            return fail_as(what, t, z)
        f = self.foot(z)
        res.touchdown_angle_error = math.atan2(f[0] - z[0], z[1] - f[1]) - alpha
        rest, lam, bottom, slid, mode = None, 1.0, False, 0.0, STICK
        while True:  # a touchdown at z
            res.contacts += 1
            mode = STICK  # the mode logged last: a touchdown starts from rest
            z, imp = self.frictional_impact(z)
            event("touchdown", t, z, impulse=imp)
            if imp is None:
                return fail(FALL, "contact_paradox", t, z)
            res.impulses.append(imp)
            res.max_impulse_ratio = max(res.max_impulse_ratio,
                                        abs(imp[0] / imp[1]) if imp[1] > 0.0 else math.inf)
            if res.contacts > p.max_contacts:
                return fail(FALL, "max_contacts", t, z)
            if rest is None:
                rest = (z[2], z[3])
            if not bottom and not z[5] < 0.0:  # an impact that leaves the base rising
                bottom, lam = True, lam_action
            from_bottom = False  # at the bottom event ydot = 0: not rising
            slip = self.choose(z, STANCE1, lam, rest)
            while True:
                why, t, z = hold(z, t, STANCE1, lam, rest, slip,
                                 {} if bottom else {"bottom": (lambda z: z[5], 1)})
                if why is res:
                    return res
                if why == "bottom":
                    event("bottom", t, z)
                    lam, bottom, from_bottom = lam_action, True, True
                    slip = self.choose(z, STANCE1, lam, rest)
                    if slip == SEPARATE:
                        break
                    from_bottom = False
                    continue
                break
            if bottom and z[5] > 0.0 and not from_bottom:
                break  # the liftoff
            # detached: the leg moves freely under the stance controller
            event("detach", t, z)
            foot0 = min(0.0, self.foot(z)[1]) - mp.FOOT_TOLERANCE
            air = AIR2 if bottom else AIR1
            while True:
                ev = {"touchdown": (lambda z, foot0=foot0: self.foot(z)[1] - foot0, -1),
                      **self.stance_failures()}
                if air == AIR1:
                    ev["bottom"] = (lambda z: z[5], 1)
                what, t, z, _ = self.run_phase(z, air, lam, rest, ev, t)
                if what == "bottom":
                    event("bottom", t, z)
                    air, lam, bottom = AIR2, lam_action, True
                    continue
                break
            if what != "touchdown":
                return fail_as(what, t, z)
        # the liftoff: the flight controller's torques, the foot held while a contact mode is
        event("liftoff", t, z)
        slip = self.choose(z, FLIGHT2, 1.0, pose0)
        if slip not in (SEPARATE, PARADOX):
            event("slip", t, z, slip=slip)  # (logged as the trace does, changed or not)
            mode = slip
            why, t, z = hold(z, t, FLIGHT2, 1.0, pose0, slip,
                             {"no_flight": (lambda z: z[5], -1)})
            if why is res:
                return res
            if why == "no_flight":
                return fail(FALL, "no_flight", t, z)
            event("detach", t, z)
        elif slip == PARADOX:
            return fail(FALL, "contact_paradox", t, z)
        # flight 2
        ground = min(0.0, self.foot(z)[1]) - mp.FOOT_TOLERANCE
        what, t, z, _ = self.run_phase(z, FLIGHT2, 1.0, pose0, {
            "apex": (lambda z: z[5], -1), "reversal": (_xdot, -1),
            "body_ground": (lambda z: z[1], -1),
            "foot_ground": (lambda z: self.foot(z)[1] - ground, -1)}, t)
        if what != "apex":
            return fail_as(what, t, z)
        event("apex", t, z)
        if not z[4] > 0.0:
            return fail(REVERSAL, "reversal", t, z)
        return _at_apex(res, z, pose0)


def _at_apex(res, z, pose0):
    """``res`` completed at the next apex ``z``: the next state and the pose's return errors."""
    res.next_state = (z[1], z[4])
    res.apex_pose_error = max(abs(z[2] - pose0[0]), abs(z[3] - pose0[1]))
    res.apex_rate_error = max(abs(z[6]), abs(z[7]))
    return res
