"""The planar point contact with Coulomb friction (models/monoped/contact.py) against
independent references: the stance modes against every solution of the Stewart-Trinkle
linear complementarity problem (the 2-D cone exact with its two edges), found by enumerating
its complementary bases; the frictional impact against Routh's process integrated in small
steps of normal impulse. Complementarity holds to 1e-9, no impact gains energy."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from models.monoped import contact as C


def _spd(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(2, 2))
    return a @ a.T + 0.05 * np.eye(2)


def lcp_solutions(a0: np.ndarray, w: np.ndarray, mu: float) -> list[np.ndarray]:
    """Every f = (f_t, f_n) solving the frictional LCP at zero slip velocity:
    z = (f_n, b+, b-, lam) >= 0, u = Mz + q >= 0, z.u = 0, with f_t = b+ - b-,
    u = (a_n, lam + a_t, lam - a_t, mu f_n - b+ - b-)."""
    e = np.array([1.0, -1.0])  # the cone's edges along t
    m = np.zeros((4, 4))
    q = np.array([a0[1], a0[0], -a0[0], 0.0])
    m[0, 0], m[0, 1:3] = w[1, 1], w[1, 0] * e
    for i, sgn in ((1, 1.0), (2, -1.0)):
        m[i, 0], m[i, 1:3], m[i, 3] = sgn * w[0, 1], sgn * w[0, 0] * e, 1.0
    m[3] = (mu, -1.0, -1.0, 0.0)
    out = []
    for basis in itertools.product((False, True), repeat=4):  # True: z_i free, u_i = 0
        idx = [i for i in range(4) if basis[i]]
        z = np.zeros(4)
        if idx:
            sub = m[np.ix_(idx, idx)]
            if abs(np.linalg.det(sub)) < 1e-14:
                continue
            z[idx] = np.linalg.solve(sub, -q[idx])
        u = m @ z + q
        if (z >= -1e-10).all() and (u >= -1e-10).all():
            f = np.array([z[1] - z[2], z[0]])
            if not any(np.allclose(f, g, atol=1e-9) for g in out):
                out.append(f)
    return out


def _check_stance_mode(mode: int, f: np.ndarray, a0: np.ndarray, w: np.ndarray, mu: float,
                       v_t: float) -> None:
    a = a0 + w @ f
    assert f[1] >= -1e-9 and a[1] >= -1e-9 and abs(f[1] * a[1]) <= 1e-9  # normal LCP
    assert abs(f[0]) <= mu * f[1] + 1e-9  # within the cone
    if mode == C.STICK:
        assert np.allclose(a, 0.0, atol=1e-9)
    elif mode in (C.SLIDE_FORWARD, C.SLIDE_BACK):
        s = 1.0 if mode == C.SLIDE_FORWARD else -1.0
        assert abs(f[0] + s * mu * f[1]) <= 1e-9 and abs(a[1]) <= 1e-9
        assert (v_t != 0 and np.sign(v_t) == s) or s * a[0] > 0  # opposes the slip
    elif mode == C.SEPARATE:
        assert np.allclose(f, 0.0) and a[1] >= 0


@pytest.mark.parametrize("seed", range(300))
def test_the_stance_mode_is_a_solution_of_the_lcp_and_the_only_one(seed):
    rng = np.random.default_rng(seed)
    w = _spd(rng)
    a0 = rng.normal(size=2) * 10
    mu = float(rng.uniform(0.0, 1.5))
    mode, ft, fn, ambiguous = C.contact_force(a0[0], a0[1], w[0, 0], w[0, 1], w[1, 1], mu,
                                              0.0, 1e-12)
    f = np.array([ft, fn])
    solutions = lcp_solutions(a0, w, mu)
    assert mode != C.PARADOX or not solutions
    if mode != C.PARADOX:
        _check_stance_mode(mode, f, a0, w, mu, 0.0)
        assert any(np.allclose(f, g, atol=1e-8) for g in solutions), (f, solutions)
    if mu * abs(w[0, 1]) < w[1, 1]:  # one point contact, W SPD: exactly one mode
        assert len(solutions) == 1 and not ambiguous and mode != C.PARADOX, solutions


@pytest.mark.parametrize("seed", range(200))
def test_a_sliding_contact_separates_or_slides_against_its_velocity(seed):
    rng = np.random.default_rng(1000 + seed)
    w = _spd(rng)
    a0 = rng.normal(size=2) * 10
    mu = float(rng.uniform(0.0, 1.5))
    v_t = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 2.0))
    mode, ft, fn, ambiguous = C.contact_force(a0[0], a0[1], w[0, 0], w[0, 1], w[1, 1], mu,
                                              v_t, 1e-12)
    d = w[1, 1] - np.sign(v_t) * mu * w[0, 1]
    if d > 0:  # well posed: one mode
        assert not ambiguous and mode in (C.SEPARATE, C.SLIDE_FORWARD, C.SLIDE_BACK)
        _check_stance_mode(mode, np.array([ft, fn]), a0, w, mu, v_t)
        assert (mode == C.SEPARATE) == (a0[1] >= 0)
    elif a0[1] < 0:  # Painleve's inconsistent case: no mode, named
        assert mode == C.PARADOX
    else:  # Painleve's indeterminate case: separate and slide both consistent
        assert mode == C.SLIDE_FORWARD + (v_t < 0) and ambiguous


def test_stick_sliding_and_separation_on_hand_built_cases():
    w = (2.0, 0.5, 1.0)  # w00, w01, w11
    # pressed down, pushed sideways a little: sticks with the force that stops it
    mode, ft, fn, _ = C.contact_force(0.1, -1.0, *w, 0.8, 0.0, 1e-12)
    assert mode == C.STICK
    assert np.allclose(np.array([[2.0, 0.5], [0.5, 1.0]]) @ [ft, fn] + [0.1, -1.0], 0)
    # pushed sideways hard: slides in the push's direction, friction on the cone's edge
    mode, ft, fn, _ = C.contact_force(5.0, -1.0, *w, 0.3, 0.0, 1e-12)
    assert mode == C.SLIDE_FORWARD and ft == pytest.approx(-0.3 * fn) and fn > 0
    # accelerating away from the ground: separates, no force
    assert C.contact_force(0.3, 2.0, *w, 0.8, 0.0, 1e-12)[:3] == (C.SEPARATE, 0.0, 0.0)


def routh_reference(v: np.ndarray, w: np.ndarray, mu: float, steps: int = 20_000
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Routh's process stepped along the normal impulse: each step slides against the slip
    velocity (dP_t = -sign(v_t) mu dp), or, at rest tangentially, sticks if the cone holds
    the impulse that keeps it at rest, else slides the way it accelerates; stops when the
    normal velocity reaches 0. Returns (P, v+)."""
    v, p = v.astype(float).copy(), np.zeros(2)
    # the normal impulse of a frictionless impact bounds the whole process's
    total = -v[1] / min(w[1, 1] - mu * abs(w[0, 1]), w[1, 1]) * 3
    dp = total / steps
    eps = 1e-9 * (abs(v[0]) + abs(v[1]) + 1)
    for _ in range(steps * 3):
        if v[1] >= 0:
            break
        if abs(v[0]) > eps:
            rate = -np.sign(v[0]) * mu
            dv = w @ [rate, 1.0] * dp
            if np.sign(v[0] + dv[0]) != np.sign(v[0]):  # stops within this step
                frac = -v[0] / dv[0]
                v, p = v + frac * dv, p + frac * dp * np.array([rate, 1.0])
                v[0] = 0.0
                continue
        else:
            r = -w[0, 1] / w[0, 0]
            rate = r if abs(r) <= mu else -np.sign(w[0, 1]) * mu
        step = min(dp, -v[1] / (w @ [rate, 1.0])[1])
        v, p = v + w @ [rate, 1.0] * step, p + np.array([rate, 1.0]) * step
        if abs(v[1]) < 1e-14:
            break
    return p, v


@pytest.mark.parametrize("seed", range(60))
def test_the_frictional_impact_is_routhss_process_and_never_gains_energy(seed):
    rng = np.random.default_rng(5000 + seed)
    w = _spd(rng)
    mu = float(rng.uniform(0.0, 1.2))
    if mu * abs(w[0, 1]) >= w[1, 1]:
        mu = 0.5 * w[1, 1] / abs(w[0, 1])
    v = np.array([rng.normal() * 2, -rng.uniform(0.1, 3.0)])
    mode, pt, pn = C.impact(v[0], v[1], w[0, 0], w[0, 1], w[1, 1], mu)
    p = np.array([pt, pn])
    after = v + w @ p
    assert mode != C.PARADOX
    assert abs(after[1]) <= 1e-9 and pn > 0 and abs(pt) <= mu * pn + 1e-12  # plastic, cone
    assert p @ (v + after) / 2 <= 1e-12  # kinetic energy never increases
    if mode == C.STICK:
        assert abs(after[0]) <= 1e-9
    else:
        assert np.sign(after[0]) == (1.0 if mode == C.SLIDE_FORWARD else -1.0)
        assert pt == pytest.approx(-np.sign(after[0]) * mu * pn) or abs(v[0]) > 0
    ref_p, ref_v = routh_reference(v, w, mu)
    np.testing.assert_allclose(p, ref_p, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(after, ref_v, rtol=1e-6, atol=1e-8)


def test_an_impact_that_cannot_stop_the_normal_velocity_is_a_paradox():
    """mu w01 > w11 while sliding forward: the normal velocity only grows more negative."""
    mode, _, _ = C.impact(1.0, -1.0, 2.0, 1.0, 0.5, 1.0)
    assert mode == C.PARADOX
