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


def _system(p: sp.csr_matrix) -> mfpt.PolicySystem:
    """The policy system of a substochastic P (the rest of each row fails)."""
    kept = np.asarray(p.sum(axis=1)).ravel()
    return mfpt.PolicySystem.from_transitions(p, 1.0 - kept, kept)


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
    system = _system(p)
    n_comp, label = sp.csgraph.connected_components(p, directed=True, connection="strong")
    assert 1 < n_comp < n  # singletons and larger components alike
    x = mfpt.BlockFactor(system).solve(system.r)
    ref = sla.spsolve(system.matrix().tocsc(), system.r)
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


def _slow_walk(n: int, leak: float) -> mfpt.PolicySystem:
    """A lazy random walk on n states (reflecting ends) losing ``leak`` per step: E[T] is
    about 1 / leak, and Krylov solvers need about n iterations to mix it."""
    i = np.arange(n)
    rows = np.r_[i, i]
    cols = np.r_[np.maximum(i - 1, 0), np.minimum(i + 1, n - 1)]
    p = sp.csr_matrix((np.full(2 * n, 0.5 * (1.0 - leak)), (rows, cols)), shape=(n, n))
    p.sum_duplicates()
    return mfpt.PolicySystem.from_transitions(p, np.full(n, leak), np.full(n, 1.0 - leak))


@pytest.mark.parametrize("seed", range(4))
def test_the_error_bound_holds_for_perturbed_solutions(seed):
    """|x - V|_inf <= error_bound(a, r, x) for any x near V, and the bound is attained
    within a factor of the condition (1 + max V): it is neither wrong nor vacuous."""
    rng = np.random.default_rng(seed)
    p = _chain([200, 1000, 3000, 500][seed], seed)
    system = _system(p)
    v, _ = mfpt.refined_solve(system, sla.splu(system.matrix().tocsc()).solve)
    for scale in (1e-12, 1e-8, 1e-4):
        x = v + scale * rng.standard_normal(len(v)) * np.maximum(v, 1.0)
        err = np.max(np.abs(x - v))
        bound = mfpt.error_bound(system, x)
        assert err <= bound
        assert bound <= 4.0 * (1.0 + v.max()) ** 2 * err  # |a| <= 2, |a^-1| <= 1 + max V


def test_the_iterative_solve_is_kept_only_where_it_is_certified(monkeypatch):
    """A well-conditioned chain is solved iteratively to within the certified tolerance of
    the LU; on a slowly mixing walk whose E[T] is 1e12 no iterative solution is certified
    (None), and :func:`mfpt.solve` falls back to the block LU."""
    monkeypatch.setattr(mfpt, "DIRECT_STATES", 0)  # every solve as on a large grid
    system = _system(_chain(5000, 7))
    ref = sla.spsolve(system.matrix().tocsc(), system.r)
    x = mfpt.certified_iterative_solve(system)
    assert x is not None
    assert np.max(np.abs(x - ref)) <= mfpt.ITERATIVE_TOL * max(1.0, ref.max())
    assert mfpt.solve(system)[2]
    leak = 1e-12
    system = _slow_walk(5000, leak)
    assert mfpt.certified_iterative_solve(system) is None
    x, error, iterated, unsolved = mfpt.solve(system)
    assert not unsolved.any()
    assert not iterated
    exact = (1.0 - leak) / leak  # every state loses the same: V = r / leak
    assert np.max(np.abs(x - exact)) <= error <= 1e-14 * exact  # refined to rounding


def test_the_refined_solve_resolves_what_the_floating_matrix_cannot():
    """A walk losing 1e-12 per step: the LU of I - P in floating point is off by about
    cond(a) eps = 1e-4 (each diagonal 1 - p_ii carries an error of 1e-16 against a leak of
    1e-12); the refinement against the exit masses gives V to rounding, and its bound says
    so; the plain LU's own bound does not certify it."""
    leak = 1e-12
    system = _slow_walk(3000, leak)
    exact = (1.0 - leak) / leak
    lu = sla.splu(system.matrix().tocsc())
    plain = lu.solve(system.r)
    assert np.max(np.abs(plain - exact)) > 1e-8 * exact
    assert mfpt.error_bound(system, plain) >= np.max(np.abs(plain - exact))
    x, error = mfpt.refined_solve(system, lu.solve)
    assert np.max(np.abs(x - exact)) <= error <= 1e-14 * exact


def test_a_certified_solution_of_a_near_singular_ring_is_that_of_the_stored_system():
    """A ring losing 1e-12 per step (E[T] ~ 1e12): an iterative solution passes the
    certificate, and it is within its bound of the exact solution of the system as
    stored, x = r / (1 - c) for the stored step probability c (not of the decimal 1e-12)."""
    from fractions import Fraction

    n, leak = 5000, 1e-12
    c = 1.0 - leak
    p = sp.csr_matrix((np.full(n, c), (np.arange(n), (np.arange(n) + 1) % n)), shape=(n, n))
    system = mfpt.PolicySystem.from_transitions(p, np.full(n, 1.0 - c), np.full(n, c))
    exact = float(Fraction(c) / (1 - Fraction(c)))
    x = mfpt.certified_iterative_solve(system)
    assert x is not None  # its residual is tiny along the near-null direction: certified
    assert np.max(np.abs(x - exact)) <= mfpt.error_bound(system, x)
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


def _random_chain(seed: int) -> markov.GridChain:
    """A hand-built chain: 6 states x (9 x 7) actions, a quarter of the pairs failing."""
    rng = np.random.default_rng(seed)
    n_states, actions = 6, (9, 7)
    pairs = n_states * int(np.prod(actions))
    rows, cols, data = [], [], []
    for k in range(pairs):
        if rng.random() < 0.25:
            continue
        c = rng.choice(n_states, size=2, replace=False)
        t = rng.random()
        rows += [k, k]
        cols += list(c)
        data += [t, 1.0 - t]
    L = sp.csr_matrix((data, (rows, cols)), shape=(pairs, n_states))
    return markov.chain_from_csr((n_states,), actions, L.data, L.indices, L.indptr)


@pytest.mark.parametrize("kernel", [markov.uniform_kernel([2, 1]),
                                    markov.gaussian_kernel([0.8, 0.0]),
                                    markov.gaussian_kernel([20.0, 1.0])])  # 161 taps: FFT
def test_the_fail_mass_is_the_weight_of_the_failing_noisy_actions(kernel):
    """m(s, a) = sum_d w(d) [a + d off the grid or the pair fails], against the double loop;
    0 exactly where no noisy outcome fails (not 1 - a sum of probabilities)."""
    chain = _random_chain(3)
    ok = chain.ok()
    m = markov.fail_mass(chain, kernel)
    w0, w1 = kernel.weights
    k0, k1 = (len(w0) - 1) // 2, (len(w1) - 1) // 2
    want = np.zeros(chain.shape)
    for s, a, b in np.ndindex(*chain.shape):
        for d, e in np.ndindex(len(w0), len(w1)):
            x, y = a + d - k0, b + e - k1
            inside = 0 <= x < chain.shape[1] and 0 <= y < chain.shape[2]
            if not inside or not ok[s, x, y]:
                want[s, a, b] += w0[d] * w1[e]
    np.testing.assert_allclose(m, want, rtol=1e-12, atol=0)
    assert ((m == 0) == (want == 0)).all()


def test_expected_steps_of_a_ring_that_leaks_1e_13_equal_the_exact_solution():
    """A ring of 40 states, each stepping to the next three with probabilities 0.1, 0.2,
    0.7 (whose floating sum is 1 - 1.1e-16), one of them leaking 1e-13 into a state that
    falls: V ~ 1e14. Against the exact rational solution of the chain as stored, the values
    are within their certified bound and resolved; 1 - (the row sums) would have put a
    spurious leak of 1e-16 on every state, 5 % of V."""
    from fractions import Fraction

    n = 40
    trap = n
    rows, cols, data = [], [], []
    for i in range(n):
        split = [0.1, 0.2, 0.7]
        if i == 0:
            split = [0.1, 0.2, 0.7 - 1e-13]
            rows.append(i)
            cols.append(trap)
            data.append(1e-13)
        for j, q in enumerate(split):
            rows.append(i)
            cols.append((i + 1 + j) % n)
            data.append(q)
    L = sp.csr_matrix((data, (rows, cols)), shape=(n + 1, n + 1))  # the trap's row fails
    chain = markov.chain_from_csr((n + 1,), (1,), L.data, L.indices, L.indptr)
    result = mfpt.expected_steps(chain, markov.uniform_kernel([0]), horizon=np.inf)
    # the stored chain exactly, its rows summing to 1 (no ring state fails):
    # sum_j!=i p_ij (V_i - V_j) = 1 on the ring, V_trap = 0
    p = [[Fraction(0)] * (n + 1) for _ in range(n + 1)]
    for i, j, q in zip(rows, cols, data, strict=True):
        p[i][j] += Fraction(q)
    a = [[sum(p[i][k] for k in range(n + 1) if k != i) if i == j else -p[i][j]
          for j in range(n)] + [Fraction(1)] for i in range(n)]
    for c in range(n):  # Gauss-Jordan on the ring's n unknowns
        piv = a[c][c]
        a[c] = [x / piv for x in a[c]]
        for i in range(n):
            if i != c and a[i][c]:
                f = a[i][c]
                a[i] = [x - f * y for x, y in zip(a[i], a[c], strict=True)]
    exact = np.array([float(a[i][n]) for i in range(n)] + [0.0])
    value = result.value.ravel()
    assert exact.max() > 1e13 and result.resolved
    assert np.max(np.abs(value - exact)) <= result.error <= 1e-12 * exact.max()
    naive = 1.0 - np.asarray(chain.L.sum(axis=1)).ravel()[:n]
    assert (naive > 0).sum() > 1  # what the row sums would have called a leak


def test_values_past_the_ceiling_are_kept_and_what_reaches_them_is_a_lower_bound():
    """A ring of 40 states leaking 1e-18 per lap (V ~ 4e19 > 2^52; its block singular in
    floating point, 1 + 1e-18 = 1) and a state that enters it with probability 1e-16, else
    falls: the ring's states are kept at their lower bound 1 / 1e-18 (capped), and the
    entry's value, 1 + 1e-16 1e18, is flagged as a lower bound; a second, short ring is
    neither."""
    n = 40
    trap, entry = n, n + 1
    rows, cols, data = [], [], []

    def add(i, j, q):
        rows.append(i)
        cols.append(j)
        data.append(q)

    for i in range(n):
        if i == 0:
            add(i, trap, 1e-18)
            add(i, 1, 1.0 - 1e-18)
        else:
            add(i, (i + 1) % n, 1.0)
    add(entry, 0, 1e-16)
    add(entry, trap, 1.0 - 1e-16)
    short = np.arange(n + 2, n + 6)  # a ring of 4 losing 1e-3 per lap: V ~ 4000
    for k, i in enumerate(short):
        if k == 0:
            add(i, trap, 1e-3)
            add(i, short[1], 1.0 - 1e-3)
        else:
            add(i, short[(k + 1) % 4], 1.0)
    m = n + 6
    L = sp.csr_matrix((data, (rows, cols)), shape=(m, m))
    chain = markov.chain_from_csr((m,), (1,), L.data, L.indices, L.indptr)
    result = mfpt.expected_steps(chain, markov.uniform_kernel([0]))
    assert result.beyond_ceiling == n
    assert result.capped[:n].all() and not result.capped[entry]
    assert np.flatnonzero(result.lower_bounds).tolist() == [entry]
    assert not result.capped[short].any() and result.resolved
    floor = (1.0 - 1e-18) / 1e-18  # the ring's lower bound: 1 / its leak a step
    assert result.value[entry] == pytest.approx(1.0 + 1e-16 * floor)  # a bound too


def test_the_values_do_not_depend_on_where_policy_iteration_starts():
    """The lander's 61 x 49 states at 3 nodes of noise (V up to 3e9): from the one-step
    greedy policy and from the optimal policy of 4 nodes (as the stage starts each level
    from the next wider one) policy iteration ends at the same values, within their bounds,
    the warm start in a third of the iterations."""
    chain = lander_chain(61, 49)
    wider = mfpt.expected_steps(chain, markov.uniform_kernel([4]))
    greedy = mfpt.expected_steps(chain, markov.uniform_kernel([3]), horizon=np.inf)
    warm = mfpt.expected_steps(chain, markov.uniform_kernel([3]), horizon=np.inf,
                               start=wider.policy)
    assert greedy.value.max() > 1e9 and greedy.resolved and warm.resolved
    assert np.max(np.abs(greedy.value - warm.value)) <= greedy.error + warm.error
    assert 3 * warm.iterations <= greedy.iterations
