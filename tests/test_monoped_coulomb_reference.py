"""The monoped's complete contact (``contact = "coulomb"``, the default) against an independent
full-step reference: ``tests/monoped_reference.py``'s :class:`CoulombStep`, written from the
documented rules (README "The monoped", ``models/monoped/contact.py``): phases by scipy's
DOP853 at rtol = atol = 1e-12 with terminal events, contact forces from KKT systems, the mode
chosen from the point contact's complementarity conditions, impacts by Routh's process.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np
import pytest

from models import monoped as mp
from models.base import OK
from tests.monoped_reference import SLIP_TOL, CoulombStep

READINGS = {"default": {}, "no_slide_limit": {"max_slide": None}}
CAUSE = {name: code for code, name in mp.FAILURE_CAUSES.items()}


def _grid_sample(n: int, seed: int) -> np.ndarray:
    axes = [a.si_values() for a in mp.AXES]
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.choice(v, n) for v in axes])


def _modes(events: list[dict]) -> list[tuple[str, float]]:
    """Event kinds (and times) with the slip events reduced to the mode changes: a touchdown
    starts from rest (stick), a slip event that keeps the mode is dropped, and of several
    slip events at one instant (the kernel's zero-length toggles where its fixed-step stick
    drifted a slip of ~1e-9 m/s) the last counts."""
    events = [e for i, e in enumerate(events)
              if not (e["kind"] == "slip" and i + 1 < len(events)
                      and events[i + 1]["kind"] == "slip" and events[i + 1]["t"] == e["t"])]
    out, mode = [], 0
    for e in events:
        kind = e["kind"]
        if kind == "touchdown":
            mode = 0
        elif kind == "slip":
            if e["slip"] == mode:
                continue
            mode = e["slip"]
            kind = f"slip{mode:+d}"
        elif kind == "failure":
            kind = "failure:" + e["cause"]
        out.append((kind, e["t"]))
    return out


def _pick(params: mp.Params) -> np.ndarray:
    """10 points that reach an apex and 2 of every failure cause of a pool of 20^4-grid nodes
    (failures with at least one touchdown: the contact is what is tested)."""
    pool = _grid_sample(3000, 11)
    d = mp.diagnostics(params, pool)
    cause, ok = d["failure_cause"], d["outcome"] == OK
    touched = d["contacts"] > 0
    rng = np.random.default_rng(3)
    picks = [rng.choice(np.flatnonzero(ok), 10, replace=False)]
    for k in np.unique(cause[touched]):
        if k > 0:
            idx = np.flatnonzero((cause == k) & touched)
            picks.append(rng.choice(idx, min(2, idx.size), replace=False))
    return pool[np.concatenate(picks)]


@functools.cache
def _compare(reading: str):
    """(reading, params, points, kernel next states, outcomes, diagnostics, reference
    results, kernel traces) of the sample of ``reading``."""
    params = dataclasses.replace(mp.Params(), **READINGS[reading])
    pts = _pick(params)
    ns, code, d = mp.step_diagnostics(params, pts)
    ref = [CoulombStep(params)(*pt) for pt in pts]
    traces = [mp.trace(params, pt, max_events=200) for pt in pts]
    return reading, params, pts, ns, code, d, ref, traces


@pytest.fixture(params=list(READINGS))
def compared(request):
    return _compare(request.param)


def test_outcomes_causes_and_touchdowns_are_identical(compared):
    _, params, _, _, code, d, ref, _ = compared
    assert [r.outcome for r in ref] == list(code)
    causes = [mp.FAILURE_CAUSES[int(c)] for c in d["failure_cause"]]
    assert [r.cause or "none" for r in ref] == causes
    assert [r.contacts for r in ref] == list(d["contacts"].astype(int))
    # the sample covers the contact: apexes, several ways to fail, slides (long ones too)
    assert (code == OK).sum() == 10 and len(set(causes)) >= 5
    # with the limit the long slides end as such; without it some lifting foot is held until
    # the base stops rising
    assert ("long_slide" if params.max_slide is not None else "no_flight") in causes
    assert (d["slide_distance"] > 1e-3).sum() >= 5


def test_next_states_and_slides_agree(compared):
    """Next states within 1e-6 (reached: ~1e-8, the kernel's fixed-step accuracy at DT); the
    slide distance within 1e-6 m, except where the slide limit ends the step: the reference
    locates the limit (slides exactly max_slide), the kernel checks it after each integration
    step (it slid a little farther)."""
    _, params, _, ns, code, d, ref, _ = compared
    ok = code == OK
    rns = np.array([r.next_state for r in ref])
    assert np.max(np.abs(ns[ok] - rns[ok])) < 1e-6
    slid = np.array([r.slide_distance for r in ref])
    long = d["failure_cause"] == CAUSE["long_slide"]
    assert np.max(np.abs(slid[~long] - d["slide_distance"][~long])) < 1e-6
    if long.any():
        assert np.allclose(slid[long], params.max_slide, rtol=0, atol=1e-12)
        assert (d["slide_distance"][long] > params.max_slide).all()
    assert np.allclose(d["max_impulse_ratio"], [r.max_impulse_ratio for r in ref],
                       rtol=1e-6, atol=1e-9)


def test_event_sequences_agree(compared):
    """The same events (touchdowns, mode changes, detachments, bottom, liftoff, apex, failure)
    in the same order, at times within 1e-6 s (reached: ~1e-8 s), and the same impulses. A
    ``long_slide`` ends the kernel's step at the end of the integration step in which the
    slide passed the limit, not where it did (the next test)."""
    _, _, pts, _, _, _, ref, traces = compared
    for pt, r, tr in zip(pts, ref, traces, strict=True):
        ours, theirs = _modes(tr["events"]), _modes(r.log)
        assert [k for k, _ in ours] == [k for k, _ in theirs], pt
        if ours[-1][0] == "failure:long_slide":  # its time: see the next test
            ours, theirs = ours[:-1], theirs[:-1]
        assert np.allclose([t for _, t in ours], [t for _, t in theirs], rtol=0, atol=1e-6), pt
        k_imp = [e["impulse"] for e in tr["events"] if e["kind"] == "touchdown"]
        r_imp = [e["impulse"] for e in r.log if e["kind"] == "touchdown"]
        assert np.allclose(k_imp, r_imp, rtol=1e-6, atol=1e-6), pt


def test_a_long_slide_is_logged_no_earlier_than_the_slide_passed_the_limit():
    """The kernel checks the slide after each integration step, so its ``long_slide`` may be
    found up to one step (DT) after the reference locates the slide at ``max_slide``; never
    before it: the failure's state is the step's end, and so should its time be."""
    _, _, pts, _, _, d, ref, traces = _compare("default")
    long = np.flatnonzero(d["failure_cause"] == CAUSE["long_slide"])
    assert long.size
    for i in long:
        fail = traces[i]["events"][-1]
        located = ref[i].log[-1]
        assert fail["cause"] == located["cause"] == "long_slide"
        assert 0.0 <= fail["t"] - located["t"] <= mp.DT, pts[i]


def test_the_reference_contact_gains_no_energy(compared):
    """The reference's own books: every impulse lies in the friction cone with p_n >= 0 and
    loses kinetic energy; the foot's normal velocity is 0 after it."""
    _, params, _, _, _, _, ref, _ = compared
    mu = params.friction_mu
    n = 0
    for r in ref:
        for e in r.log:
            if e["kind"] != "touchdown":
                continue
            z, P = e["z"], e["impulse"]
            M = mp.mass_matrix(params, z[2], z[3])
            J = mp.foot_jacobian(params, z[2], z[3])
            before = z[4:] - np.linalg.solve(M, J.T @ P)
            assert P[1] >= 0.0 and abs(P[0]) <= mu * P[1] * (1 + 1e-12)
            assert z[4:] @ M @ z[4:] <= before @ M @ before * (1 + 1e-12)
            assert abs((J @ z[4:])[1]) < 1e-12
            n += 1
    assert n >= 20


def test_routh_impacts_agree_with_the_kernel_in_every_branch():
    """The reference's piecewise-linear Routh process against ``models.monoped.impact`` on
    touchdown configurations with random pre-impact velocities: the impulse and the state
    after it agree in every branch of the process (a stick from rest; from rest a slide where
    the sticking impulse leaves the cone; a slide through the compression; a slide that stops
    and sticks; one that stops and slides back). The touchdown configurations have
    |w01 / w00| <= 0.27, so the sticking impulse leaves the cone (the last two branches) only
    with less friction: mu = 0.8 and 0.1."""
    base = mp.Params()
    rng = np.random.default_rng(1)
    configs = [ev["z"] for pt in _grid_sample(60, 2)
               for ev in mp.trace(base, pt)["events"] if ev["kind"] == "touchdown"]
    assert len(configs) >= 30
    paths = {}
    for z0, mu in itertools.product(configs, (0.8, 0.1)):
        params = dataclasses.replace(base, friction_mu=mu)
        ref = CoulombStep(params)
        M = mp.mass_matrix(params, z0[2], z0[3])
        J = mp.foot_jacobian(params, z0[2], z0[3])
        for _ in range(5):
            z = np.array(z0, float)
            z[4:] = rng.normal(0.0, 1.5, 4)
            if rng.random() < 0.3:  # from rest: no slip velocity before the impact
                u = np.linalg.solve(M, J[0])
                z[4:] -= u * (J[0] @ z[4:]) / (J[0] @ u)
            if not (J @ z[4:])[1] < -0.05:
                continue
            after, P = mp.impact(params, z)
            mine, Q = ref.frictional_impact(z)
            assert Q is not None
            scale = max(1.0, float(np.abs(Q).max()))
            assert np.allclose(P, Q, rtol=0, atol=1e-9 * scale)
            assert np.allclose(after, mine, rtol=0, atol=1e-9 * scale)
            path = tuple("stick" if x == "stick" else "slide" for x in ref.impact_path)
            if len(ref.impact_path) == 2 and ref.impact_path[1] != "stick":
                path = ("slide", "slide back")
            if abs((J @ z[4:])[0]) <= SLIP_TOL:
                path = ("rest",) + path
            paths[path] = paths.get(path, 0) + 1
    for branch in (("rest", "stick"), ("rest", "slide"), ("slide",), ("slide", "stick"),
                   ("slide", "slide back")):
        assert paths.get(branch, 0) >= 3, (branch, paths)
