"""The policy evaluation of the stochastic stage on large state grids: the block triangular
solve over strongly connected components equals one sparse LU, on random substochastic
chains with transient and recurrent parts and on a 2-D-state model's chain end to end."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from pipeline.algorithms import markov, mfpt
from tests.conftest import ROOT


def _chain(n: int, seed: int) -> sp.csr_matrix:
    """P: a few strongly connected blocks, transient states stepping into later ones, every
    row losing some mass (so every state falls with probability 1)."""
    rng = np.random.default_rng(seed)
    rows, cols = [], []
    for i in range(n):
        k = rng.integers(1, 5)
        forward = rng.integers(i, n, size=k)  # mostly towards later states: transient
        rows += [i] * k
        cols += list(forward)
        if rng.random() < 0.3:  # some steps back: cycles, hence larger components
            rows.append(i)
            cols.append(int(rng.integers(max(0, i - 20), i + 1)))
    p = sp.csr_matrix((rng.random(len(rows)), (rows, cols)), shape=(n, n))
    p.sum_duplicates()
    mass = np.asarray(p.sum(axis=1)).ravel()
    return sp.diags(rng.uniform(0.3, 0.999999, n) / mass) @ p


@pytest.mark.parametrize("seed", range(6))
def test_the_block_solve_equals_one_lu(seed):
    n = [30, 200, 1000, 3000, 50, 5000][seed]
    p = _chain(n, seed)
    a = (sp.identity(n, format="csr") - p).tocsr()
    r = np.asarray(1.0 - p.sum(axis=1)).ravel()  # the chance to fall: E[T] = (I - P)^-1 r
    n_comp, label = sp.csgraph.connected_components(p, directed=True, connection="strong")
    assert 1 < n_comp < n  # singletons and larger components alike
    x = mfpt.block_triangular_solve(a, r)
    ref = sla.spsolve(a.tocsc(), r)
    assert np.allclose(x, ref, rtol=1e-10, atol=0)


def lander_chain(n_h: int, n_v: int) -> markov.GridChain:
    """examples/lander's chain on n_h x n_v states x 11 thrusts."""
    sys.path.insert(0, str(ROOT / "examples" / "lander"))
    try:
        lander = importlib.import_module("lander")
    finally:
        sys.path.pop(0)
    h, v, u = np.linspace(10, 100, n_h), np.linspace(-12, 12, n_v), np.linspace(0, 3.24, 11)
    pts = np.stack(np.meshgrid(h, v, u, indexing="ij"), -1).reshape(-1, 3)
    nxt, code = lander.step(lander.Params(), pts, 0.0)
    return markov.grid_chain(code.reshape(n_h, n_v, 11), nxt.reshape(n_h, n_v, 11, 2), [h, v])


def test_expected_steps_on_a_2d_state_grid_do_not_depend_on_the_solver(monkeypatch):
    chain = lander_chain(31, 25)
    kernel = markov.uniform_kernel([3])
    direct = mfpt.expected_steps(chain, kernel)
    monkeypatch.setattr(mfpt, "DIRECT_STATES", 0)
    blocks = mfpt.expected_steps(chain, kernel)
    assert direct.iterations > 1 and (~direct.reaches_safe).sum() > 100
    assert np.allclose(blocks.value, direct.value, rtol=1e-9, atol=0)
    assert (blocks.policy == direct.policy).all()


def _slow_walk(n: int, leak: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """A lazy random walk on n states (reflecting ends) losing ``leak`` per step: E[T] is
    about 1 / leak, and Krylov solvers need about n iterations to mix it."""
    i = np.arange(n)
    rows = np.r_[i, i]
    cols = np.r_[np.maximum(i - 1, 0), np.minimum(i + 1, n - 1)]
    p = sp.csr_matrix((np.full(2 * n, 0.5 * (1.0 - leak)), (rows, cols)), shape=(n, n))
    p.sum_duplicates()
    return p, np.asarray(p.sum(axis=1)).ravel()


@pytest.mark.parametrize("seed", range(4))
def test_the_error_bound_holds_for_perturbed_solutions(seed):
    """|x - V|_inf <= error_bound(a, r, x) for any x near V, and the bound is attained
    within a factor of the condition (1 + max V): it is neither wrong nor vacuous."""
    rng = np.random.default_rng(seed)
    p = _chain([200, 1000, 3000, 500][seed], seed)
    a = (sp.identity(p.shape[0], format="csr") - p).tocsr()
    r = np.asarray(p.sum(axis=1)).ravel()  # the chance a step does not fail
    v = sla.spsolve(a.tocsc(), r)
    for scale in (1e-12, 1e-8, 1e-4):
        x = v + scale * rng.standard_normal(len(v)) * np.maximum(v, 1.0)
        err = np.max(np.abs(x - v))
        bound = mfpt.error_bound(a, r, x)
        assert err <= bound
        assert bound <= 4.0 * (1.0 + v.max()) ** 2 * err  # |a| <= 2, |a^-1| <= 1 + max V


def test_the_iterative_solve_is_kept_only_where_it_is_certified(monkeypatch):
    """A well-conditioned chain is solved iteratively to within the certified tolerance of
    the LU; on a slowly mixing walk whose E[T] is 1e12 no iterative solution is certified
    (None), and :func:`mfpt.solve` falls back to the block LU."""
    monkeypatch.setattr(mfpt, "DIRECT_STATES", 0)  # every solve as on a large grid
    p = _chain(5000, 7)
    a = (sp.identity(p.shape[0], format="csr") - p).tocsr()
    r = np.asarray(p.sum(axis=1)).ravel()
    ref = sla.spsolve(a.tocsc(), r)
    x = mfpt.certified_iterative_solve(a, r)
    assert x is not None
    assert np.max(np.abs(x - ref)) <= mfpt.ITERATIVE_TOL * max(1.0, ref.max())
    assert mfpt.solve(a, r)[1]
    p, r = _slow_walk(5000, 1e-12)
    a = (sp.identity(p.shape[0], format="csr") - p).tocsr()
    assert mfpt.certified_iterative_solve(a, r) is None
    x, iterated = mfpt.solve(a, r)
    assert not iterated
    assert np.allclose(x, sla.spsolve(a.tocsc(), r), rtol=1e-6)
    assert x.min() > 1e11


def test_a_certified_solution_of_a_near_singular_ring_is_that_of_the_stored_system():
    """A ring losing 1e-12 per step (E[T] ~ 1e12): an iterative solution passes the
    certificate, and it is within its bound of the exact solution of the system as
    stored, x = r / (1 - c) for the stored step probability c (not of the decimal 1e-12)."""
    from fractions import Fraction

    n, leak = 5000, 1e-12
    c = 1.0 - leak
    p = sp.csr_matrix((np.full(n, c), (np.arange(n), (np.arange(n) + 1) % n)), shape=(n, n))
    a = (sp.identity(n, format="csr") - p).tocsr()
    r = np.full(n, c)
    exact = float(Fraction(c) / (1 - Fraction(c)))
    x = mfpt.certified_iterative_solve(a, r)
    assert x is not None  # its residual is tiny along the near-null direction: certified
    assert np.max(np.abs(x - exact)) <= mfpt.error_bound(a, r, x)
    assert abs(exact / ((1 - leak) / leak) - 1) > 1e-5  # the decimal leak is another system


def test_expected_steps_on_a_2d_state_grid_equal_through_every_solver(monkeypatch):
    """The lander's policy iteration: one LU per evaluation, the certified iterative solves,
    and the block LU alone (no iterative solution accepted) give the same values."""
    chain = lander_chain(61, 49)
    kernel = markov.uniform_kernel([4])  # every state falls surely, V up to the thousands
    direct = mfpt.expected_steps(chain, kernel)
    assert (~direct.reaches_safe).all() and direct.value.max() > 100
    monkeypatch.setattr(mfpt, "DIRECT_STATES", 0)
    calls = []
    real = mfpt.certified_iterative_solve
    monkeypatch.setattr(mfpt, "certified_iterative_solve",
                        lambda *a: calls.append(real(*a)) or calls[-1])
    iterative = mfpt.expected_steps(chain, kernel)
    assert calls and all(x is not None for x in calls)  # every evaluation certified
    monkeypatch.setattr(mfpt, "ITERATIVE_TOL", 0.0)  # no iterative solution passes
    blocks = mfpt.expected_steps(chain, kernel)
    for other in (iterative, blocks):
        assert np.allclose(other.value, direct.value, rtol=1e-9, atol=0)
        assert (other.policy == direct.policy).all()
