"""Expected steps before a fall (mean first-passage time to failure, MFPT) on the grid's
Markov chain (:mod:`pipeline.algorithms.markov`), policy-free and for a given
policy (beyond the paper: docs/method.md, 'Stochastic robustness').

With T the number of steps taken before the first fall,

    V(s) = max over policies of E[T | s_0 = s],
    V(s) = max_a sum_d w(d) ok(s, a + d) (1 + sum_c lambda_c V(c))      (Bellman).

The states split in three, exactly (boolean fixed points on the chain's support):
N (never failing: some policy never falls, V = inf; S_R of the invariant mode for a box),
A (outside N, some policy reaches N with a probability > 0: V = inf too), and R, where every
policy falls with probability 1 and V is finite. No step leads from R into A or N (it would
put its state in A), so on R the problem stands alone, and Howard's policy iteration solves
it exactly: evaluate a policy pi by one sparse linear solve, (I - P_pi) V = r_pi (r the
probability that a step does not fail), improve it greedily, until no state's action
changes. Value iteration needs about max V iterations to converge (thousands near a
threshold), policy iteration a few dozen.

A policy's system is kept as its off-diagonal probabilities p_ij and exit masses m_i (the
chance to fail, summed from the failing weights; :class:`PolicySystem`): a_ii = m_i +
sum_j!=i p_ij, and every residual r_i - m_i x_i - sum_j p_ij (x_i - x_j) is summed in
double-double. a is an M-matrix with a (1 + V) >= 1, so a^-1 >= 0 and a^-1 1 <= 1 + V, hence
|x - V|_inf <= (1 + max V) |r - a x|_inf (:func:`error_bound`). It is solved by the sparse
LU of its strongly connected components (:class:`BlockFactor`), refined against the exact
residual until the bound of the correction stops falling (:func:`refined_solve`); on a
large state grid an iterative solve (BiCGSTAB, then GMRES, from the previous policy's
values) is tried first and kept only if its bound is within ITERATIVE_TOL of max V. Near a
noise threshold V reaches 1e15: 1 - sum_j p_ij would carry 1e-16 of spurious leak on every
row, more than the true one there. Improvement compares advantages Q(s, a) - V(s) computed
from value differences (:func:`_advantages`), so the values do not depend on the start
policy. Values past CEILING (2^52 steps, where V + 1 = V) are kept as lower bounds; states
below the horizon that reach them are flagged (``lower_bounds``).

Values are reported capped at ``horizon`` (default 10^4 steps): V >= horizon (and V = inf)
reads "at least the horizon", flagged where the cap binds.

For one policy, E[T] is the same solve with the policy fixed (:func:`policy_mfpt`); its
metastable view: the largest eigenvalue lambda of P_pi on the states that fall with
probability 1, whose eigenvector is the quasi-stationary distribution q. Started in q, T is
geometric: E_q[T] = sum_s q(s) V_pi(s) = lambda / (1 - lambda) (the steps taken before the
fall) -- the check :func:`metastable` returns.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

from pipeline.algorithms.markov import (
    GridChain,
    NoiseKernel,
    fail_mass,
    lands_in,
    never_failing,
    noisy,
    reach_order,
    support,
)

HORIZON = 10_000  #: the cap of reported values [steps]
MAX_ITERATIONS = 200  #: of policy iteration (it stops when no action changes)
DIRECT_STATES = 20_000  #: policy evaluations of up to this many states: no iterative solve tried
#: an iterative evaluation is kept if its certified error is at most this times max(1, max V)
ITERATIVE_TOL = 1e-9
#: values are resolved if their certified error is at most this times max(1, max V)
RESOLVED_TOL = 1e-9
BICGSTAB_ITERATIONS = 300  #: tried first (the cheapest per iteration), then GMRES
RESTART = 100  #: GMRES's restart length (the error bound is checked after every cycle)
ITERATIVE_CYCLES = 10  #: GMRES restart cycles before the evaluation falls back to LU
REFINEMENTS = 40  #: corrections of an LU solution, at most (one is usually enough)
CONTRACTION = 0.5  #: refinement goes on while each correction cuts the bound by this
#: values past this many steps are kept as lower bounds: one more step is below their rounding
CEILING = 2.0**52
IMPROVEMENT_TOL = 1e-12  #: an action replaces the policy's if better by this times its terms
REFINED_TOL = 1e-14  #: an LU solution is refined until its error is at most this times max V


@dataclass(frozen=True)
class ExpectedSteps:
    """The policy-free expected steps before a fall under one noise kernel."""

    value: np.ndarray  #: V(s) capped at ``horizon`` (float, state shape)
    capped: np.ndarray  #: V(s) >= horizon (including inf), bool
    never_fails: np.ndarray  #: N (bool, state shape)
    reaches_safe: np.ndarray  #: A | N: V = inf (bool)
    policy: np.ndarray  #: the maximising action per state (flat action index; -1: none)
    horizon: float
    iterations: int  #: of policy iteration
    residual: float  #: max |V - max_a Q(V)| / max(V, 1) on R (the Bellman equation's error)
    converged: bool = True  #: False: MAX_ITERATIONS reached (the values are the policy's)
    #: certified bound on |value - V_pi| over R of the last policy's evaluation (inf: none
    #: attainable in double precision, :func:`error_bound`; 0: R empty)
    error: float = 0.0
    #: error <= RESOLVED_TOL max(1, max V) (V uncapped): the values are resolved
    resolved: bool = True
    #: states whose value passed CEILING or that double precision cannot solve: kept at a
    #: lower bound (reported capped)
    beyond_ceiling: int = 0
    #: states below the horizon whose value is a lower bound: kept at one, or reaching such
    #: states with a probability > 0 (bool, state shape; None: not computed, as for a
    #: stored result of an earlier version)
    lower_bounds: np.ndarray | None = None


def _pair_index(chain: GridChain, states: np.ndarray, action: np.ndarray,
                offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat pair indices of (state, action + offset) per state and offset, and whether the
    noisy action is on the grid (action: flat action index; offsets: (K, n_action_axes))."""
    a = np.array(np.unravel_index(action, chain.action_shape)).T  # (n, m)
    noisy_a = a[:, None, :] + offsets[None, :, :]  # (n, K, m)
    inside = np.all((noisy_a >= 0) & (noisy_a < np.array(chain.action_shape)), axis=-1)
    flat_a = np.ravel_multi_index(tuple(np.moveaxis(np.where(inside[..., None], noisy_a, 0),
                                                    -1, 0)), chain.action_shape)
    n_actions = int(np.prod(chain.action_shape))
    return states[:, None] * n_actions + flat_a, inside


def _offsets(kernel: NoiseKernel) -> tuple[np.ndarray, np.ndarray]:
    """Every noisy offset (K, n_action_axes) and its weight (product over axes)."""
    grids = np.meshgrid(*[np.arange(len(w)) - (len(w) - 1) // 2 for w in kernel.weights],
                        indexing="ij")
    offsets = np.stack([g.ravel() for g in grids], axis=1)
    weights = np.ones(len(offsets))
    for j, w in enumerate(kernel.weights):
        weights *= w[offsets[:, j] + (len(w) - 1) // 2]
    return offsets, weights


def policy_matrix(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray,
                  states: np.ndarray
                  ) -> tuple[scipy.sparse.csr_matrix, np.ndarray, np.ndarray]:
    """P_pi (states x all states), and the probabilities that a step fails (m_pi) and that it
    does not (r_pi), of the flat action ``policy[s]`` at each of ``states``: each summed
    from its own weights, so m_pi is 0 exactly where no noisy outcome fails and r_pi where
    every one does."""
    offsets, w = _offsets(kernel)
    pairs, inside = _pair_index(chain, states, policy[states], offsets)
    weight = np.where(inside, w[None, :], 0.0)  # a noisy action off the grid fails
    steps = inside & (np.diff(chain.L.indptr)[pairs] > 0)
    fail = np.sum(np.where(steps, 0.0, w[None, :]), axis=1)
    # rows of L for every (state, offset), scaled by its weight, summed per state
    select = scipy.sparse.csr_matrix(
        (weight.ravel(), (np.repeat(np.arange(len(states)), len(w)), pairs.ravel())),
        shape=(len(states), chain.L.shape[0]))
    return (select @ chain.L).tocsr(), fail, np.sum(np.where(steps, w[None, :], 0.0), axis=1)


@dataclass(frozen=True)
class PolicySystem:
    """a V = r for a = I - P_pi on n states that fall surely, kept as its off-diagonal
    probabilities and exit masses: a_ij = -p_ij (i != j), a_ii = exit_i + sum_j!=i p_ij.

    exit_i = 1 - sum_j p_ij (the chance to fail, plus the steps to states outside the
    system, whose value is 0) is summed from those masses themselves, never as the
    difference: a row that cannot leak sums to 0 exactly, and the residual r - a x is
    computed as r_i - exit_i x_i - sum_j p_ij (x_i - x_j), free of the cancellation that
    1 - p_ii would bring where V is 1e12."""

    off: scipy.sparse.csr_matrix  #: p_ij >= 0, i != j (n x n)
    exit: np.ndarray  #: exit_i >= 0
    r: np.ndarray  #: the probability that the step does not fail

    @classmethod
    def from_transitions(cls, p: scipy.sparse.spmatrix, exit: np.ndarray, r: np.ndarray
                         ) -> PolicySystem:
        """The system of P (n x n, its diagonal dropped: it is implied by the rest)."""
        off = scipy.sparse.csr_matrix(p, copy=True)
        off.setdiag(0.0)
        off.eliminate_zeros()
        off.sort_indices()
        return cls(off, np.asarray(exit, float), np.asarray(r, float))

    @property
    def n(self) -> int:
        return len(self.r)

    def matrix(self) -> scipy.sparse.csr_matrix:
        """a in floating point, the diagonal summed from positive terms."""
        d = self.exit + np.asarray(self.off.sum(axis=1)).ravel()
        return (scipy.sparse.diags(d) - self.off).tocsr()


def _evaluate(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray,
              states: np.ndarray, guess: np.ndarray | None = None, iterative: bool = True,
              known: np.ndarray | None = None
              ) -> tuple[np.ndarray, float, bool, np.ndarray]:
    """(E[T] on ``states``, its certified error bound, whether an iterative solve was
    certified, where it is a lower bound only (:func:`solve`)): ``states`` fall with
    probability 1 under the policy, a step to any other
    state has the value ``known`` there (0 by default); ``guess``: a start for an iterative
    solve (e.g. the previous policy's values), tried if ``iterative``."""
    p, fail, r = policy_matrix(chain, kernel, policy, states)
    if len(states) == chain.n_states:
        return solve(PolicySystem.from_transitions(p, fail, r), guess, iterative)
    outside = np.ones(chain.n_states, dtype=bool)
    outside[states] = False
    exit = fail + p @ outside.astype(float)  # steps out of the system
    if known is not None:
        r = r + p @ np.where(outside, known, 0.0)
    return solve(PolicySystem.from_transitions(p[:, states], exit, r), guess, iterative)


def solve(system: PolicySystem, guess: np.ndarray | None = None, iterative: bool = True
          ) -> tuple[np.ndarray, float, bool, np.ndarray]:
    """(x with a x = r, its certified error bound, whether x is an iterative solution, the
    states double precision cannot solve: x is a lower bound there, the bound is of the
    others given those).

    Beyond DIRECT_STATES unknowns, if ``iterative``, BiCGSTAB / GMRES when its error is
    certified (:func:`certified_iterative_solve`); else the LU by blocks
    (:class:`BlockFactor`), refined (:func:`refined_solve`); a component it cannot solve is
    given a lower bound of its values, its rows left out of the bound."""
    if system.n > DIRECT_STATES and iterative:
        x = certified_iterative_solve(system, guess)
        if x is not None:
            return x, error_bound(system, x), True, np.zeros(system.n, dtype=bool)
    factor = BlockFactor(system)
    x, error = refined_solve(system, factor.solve, factor.beyond, factor.solve(system.r, None))
    return x, error, False, factor.beyond


def residual(system: PolicySystem, x: np.ndarray, b: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """(b - a x, a bound on its own rounding per row), b = r by default: every row summed in
    double-double (Ogita, Rump and Oishi's Dot2) over the terms -exit_i x_i and
    -p_ij (x_i - x_j), the differences exact (TwoSum). The bound is
    2 eps |res| + gamma_2k^2 (|b| + exit |x| + sum p |x_i - x_j|), k terms in a row."""
    off = system.off
    b = system.r if b is None else b
    res = np.empty(system.n)
    size = np.empty(system.n)
    _residual_dot2(off.indptr, off.indices, off.data, system.exit,
                   np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(b, dtype=float),
                   res, size)
    eps = np.finfo(float).eps
    k = 2 * (int(np.max(np.diff(off.indptr), initial=0)) + 2)
    gamma = k * eps / (1.0 - k * eps)
    return res, 2.0 * eps * np.abs(res) + gamma * gamma * 1.01 * size


def error_bound(system: PolicySystem, x: np.ndarray) -> float:
    """A bound on |x - V|_inf, V = a^-1 r >= 0: a is an M-matrix with a (1 + V) >= 1, so
    a^-1 >= 0 and a^-1 1 <= 1 + V, hence e <= (1 + max V) b for b >= |r - a x|_inf, and
    with max V <= max x + e, e <= (1 + max x) b / (1 - b) (inf if b >= 1)."""
    if not len(x):
        return 0.0
    res, rounding = residual(system, x)
    return _bound(float(np.max(np.abs(res) + rounding)), float(np.max(x, initial=0.0)))


def _bound(b: float, top: float, extra: float = 0.0) -> float:
    """e <= ((1 + max V) b + extra) with max V <= top + e: ((1 + top) b + extra) / (1 - b)."""
    return ((1.0 + top) * b + extra) / (1.0 - b) if b < 1.0 else np.inf


def refined_solve(system: PolicySystem, factor: Callable[[np.ndarray], np.ndarray],
                  fixed: np.ndarray | None = None, x: np.ndarray | None = None
                  ) -> tuple[np.ndarray, float]:
    """(x, its error bound): x = factor(r) (or the ``x`` given), then corrected by
    d = factor(r - a x) up to REFINEMENTS times (``factor``: an approximate a^-1, e.g. the
    LU of :meth:`PolicySystem.matrix`); the states ``fixed`` keep their values (their rows
    left out: the bound is of the others, given those).

    After a correction, V - (x + d) = a^-1 (rho - a d) for the exact residual rho of x, so
    |V - (x + d)| <= (1 + max V) (|res - a d| + the rounding of both residuals) + the
    rounding of x + d: the bound of the refined x is the residual of its correction, far
    below (1 + max V) |r - a x| where V is large but varies slowly (a residual cannot go
    below eps |x|)."""
    eps = np.finfo(float).eps
    x = factor(system.r) if x is None else x
    free = np.ones(system.n, dtype=bool) if fixed is None else ~fixed
    if not free.any():
        return x, 0.0

    def bounded_residual(v: np.ndarray, b: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
        res, rounding = residual(system, v, b)
        return np.where(free, res, 0.0), np.where(free, rounding, 0.0)

    res, rounding = bounded_residual(x)
    top = float(np.max(x[free]))
    error = _bound(float(np.max(np.abs(res) + rounding)), top)
    for _ in range(REFINEMENTS):
        if error <= REFINED_TOL * max(1.0, top):
            break
        d = factor(res)
        res_d, rounding_d = bounded_residual(d, res)
        y = x + d
        if not np.all(np.isfinite(y)):
            break
        top = float(np.max(y[free]))
        bound = _bound(float(np.max(np.abs(res_d) + rounding_d + rounding)), top, eps * top)
        if not bound < error:
            break
        x, error, last = y, bound, error
        if error > CONTRACTION * last:  # stagnating: the LU's own error is reached
            break
        res, rounding = bounded_residual(x)
    return x, error


def certified_iterative_solve(system: PolicySystem, guess: np.ndarray | None = None
                              ) -> np.ndarray | None:
    """x with a x = r by Jacobi-preconditioned BiCGSTAB, then GMRES(RESTART), from ``guess``
    (or 0), once its :func:`error_bound` is at most ITERATIVE_TOL max(1, max x) (checked after
    BiCGSTAB and after every GMRES restart cycle, ITERATIVE_CYCLES at most); else None."""
    a = system.matrix()
    r = system.r
    x = np.zeros(len(r)) if guess is None else np.where(np.isfinite(guess), guess, 0.0)
    jacobi = scipy.sparse.diags(1.0 / a.diagonal())

    def certified(x: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(x))) and error_bound(system, x) <= ITERATIVE_TOL * max(
            1.0, float(np.max(x, initial=0.0)))

    y, _ = scipy.sparse.linalg.bicgstab(a, r, x0=x, rtol=1e-15, atol=0.0,
                                        maxiter=BICGSTAB_ITERATIONS, M=jacobi)
    if certified(y):
        return y
    x = y if np.all(np.isfinite(y)) else x
    for _ in range(ITERATIVE_CYCLES):
        x, _ = scipy.sparse.linalg.gmres(a, r, x0=x, rtol=1e-15, atol=0.0, restart=RESTART,
                                         maxiter=1, M=jacobi)
        if not np.all(np.isfinite(x)):
            return None
        if certified(x):
            return x
    return None


class BlockFactor:
    """a^-1 by the strongly connected components of a's graph, successors first.

    Ordered by components, a is block triangular: a component's unknowns depend on its own
    and on those of the components it steps into. Components are solved level by level
    (a level: those whose successors are all solved), a single state by one division, a
    larger component by the sparse LU of its own block (factored once), the solved values
    on the right. A policy on a 2-D state grid is mostly transient (on the lander's
    301 x 241 states: one component of about 40,000 states and 33,000 single ones), and LU's
    fill-in grows faster than the block (BENCHMARKS.md, 'Stochastic robustness on a 2-D
    state').

    A component whose every state leaks (fails or steps out of it) at most 1 / CEILING per
    step is not factored (its block may be singular in floating point): each of its states
    takes at least CEILING steps to leave it (P(T > t) >= (1 - 1/CEILING)^t), so it is
    given a value (``beyond``) rather than solved."""

    def __init__(self, system: PolicySystem) -> None:
        a = system.matrix()
        self.n = system.n
        n_comp, label = scipy.sparse.csgraph.connected_components(a, directed=True,
                                                                  connection="strong")
        coo = a.tocoo()
        cross = label[coo.row] != label[coo.col]
        succ = scipy.sparse.csr_matrix((np.ones(int(cross.sum())), (label[coo.row[cross]],
                                                                    label[coo.col[cross]])),
                                       shape=(n_comp, n_comp))
        succ.sum_duplicates()
        pred = succ.T.tocsr()
        waiting = np.diff(succ.indptr)  # successor components not yet solved
        members = np.argsort(label, kind="stable")
        start = np.concatenate([[0], np.cumsum(np.bincount(label, minlength=n_comp))])
        size = np.diff(start)
        diagonal = a.diagonal()
        off = system.off.tocoo()
        leaving = off.data * (label[off.row] != label[off.col])
        leak = system.exit + np.bincount(off.row, weights=leaving, minlength=self.n)
        self.beyond = np.zeros(self.n, dtype=bool)  #: the states of unsolved components
        #: on them, a lower bound of V: (1 - l) / l for l the component's largest leak a step
        self.floor = np.zeros(self.n)
        self.levels: list[tuple[np.ndarray, scipy.sparse.csr_matrix, np.ndarray, list]] = []
        level = np.flatnonzero(waiting == 0)
        while len(level):
            s = members[start[level[size[level] == 1]]]
            blocks = []
            for c in level[size[level] > 1]:
                idx = members[start[c]:start[c + 1]]
                rows = a[idx]
                lu = self._factor(system, idx, rows, leak[idx])
                if lu is None:
                    most = float(np.max(leak[idx]))
                    self.beyond[idx] = True
                    self.floor[idx] = (1.0 - most) / most if most > 0 else np.inf
                    continue
                blocks.append((idx, rows, lu))
            # x[s] is still 0 when its row is applied: the product skips the diagonal
            self.levels.append((s, a[s], diagonal[s], blocks))
            before = pred[level]  # each predecessor loses one unsolved successor
            np.subtract.at(waiting, before.indices, 1)
            touched = np.unique(before.indices)
            level = touched[waiting[touched] == 0]

    @staticmethod
    def _factor(system: PolicySystem, idx: np.ndarray, rows: scipy.sparse.csr_matrix,
                leak: np.ndarray) -> Any:
        """The LU of a component's block, or None where double precision cannot solve it:
        its leak at most 1 / CEILING a step everywhere, a block singular in floating point,
        or E[steps in it] (a^-1 1 on the block, refined) not certified within RESOLVED_TOL
        (V there reaches about 1 / eps, e.g. a single state leaking 1e-15 in a component of
        a thousand)."""
        if np.max(leak) * CEILING <= 1.0:
            return None
        try:
            lu = scipy.sparse.linalg.splu(rows[:, idx].tocsc())
        except RuntimeError:  # exactly singular in floating point
            return None
        block = PolicySystem(system.off[idx][:, idx].tocsr(), leak, np.ones(len(idx)))
        stay, error = refined_solve(block, lu.solve)
        certified = (np.all(np.isfinite(stay)) and float(np.min(stay)) > 0.0
                     and error <= RESOLVED_TOL * float(np.max(stay)))
        return lu if certified else None

    def solve(self, b: np.ndarray, beyond: float | None = 0.0) -> np.ndarray:
        """x with a x = b; on the unsolved components ``beyond`` (0: for a correction), or
        their lower bound (:attr:`floor`) if None."""
        x = (self.floor.copy() if beyond is None
             else np.where(self.beyond, beyond, 0.0))
        for s, rows, diagonal, blocks in self.levels:
            if len(s):
                x[s] = (b[s] - rows @ x) / diagonal
            for idx, block_rows, lu in blocks:
                x[idx] = lu.solve(b[idx] - block_rows @ x)  # x[idx] still 0
        return x


@numba.njit(cache=True, nogil=True)
def _residual_dot2(indptr, indices, data, exit, x, b, out, size):  # pragma: no cover
    """out_i = b_i - exit_i x_i - sum_j p_ij (x_i - x_j) with TwoSum / TwoProduct (Dekker's
    split) error terms; size_i = |b_i| + exit_i |x_i| + sum_j p_ij |x_i - x_j|."""
    split = 134217729.0  # 2^27 + 1
    for i in range(len(b)):
        hi, lo = b[i], 0.0
        total = abs(b[i])
        for j in range(indptr[i] - 1, indptr[i + 1]):
            if j < indptr[i]:  # the exit term
                u, dh, dl = -exit[i], x[i], 0.0
            else:
                u = -data[j]
                xj = -x[indices[j]]
                dh = x[i] + xj  # TwoSum: dh + dl = x_i - x_j exactly
                bb = dh - x[i]
                dl = (x[i] - (dh - bb)) + (xj - bb)
            p = u * dh
            total += abs(p)
            cu = split * u
            uh = cu - (cu - u)
            ul = u - uh
            cv = split * dh
            vh = cv - (cv - dh)
            vl = dh - vh
            pe = ((uh * vh - p) + uh * vl + ul * vh) + ul * vl + u * dl
            t = hi + p
            bb = t - hi
            lo += ((hi - (t - bb)) + (p - bb)) + pe
            hi = t
        out[i] = hi + lo
        size[i] = total


def _advantages(chain: GridChain, kernel: NoiseKernel, value: np.ndarray, fail: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """(Q(s, a) - V(s), the size of its terms) per state and flat action, for finite V:

        Q(s, a) - V(s) = sum_d w(d) ok(s, a + d) (1 + E_lambda[V - V(s)]) - m(s, a) V(s)

    (``fail``: m(s, a), :func:`markov.fail_mass`, states x actions), free of the
    cancellation of Q - V where V is large and nearly constant, so that policy improvement
    sees the gain of a step in values of 1e12; the size, 1 + the same sum over |terms| +
    m V, bounds its rounding (a few thousand eps times the size)."""
    L = chain.L
    step = np.empty(L.shape[0])
    size = np.empty(L.shape[0])
    v = np.ascontiguousarray(value, dtype=float).ravel()
    _step_gain(L.indptr, L.indices, L.data, v, int(np.prod(chain.action_shape)), step, size)
    # each window summed on its own: a running sum would carry the rounding of the row's
    # largest gains (those of actions that fall, -V) into every window
    gain = noisy(step.reshape(chain.shape), kernel, chain.n_state_axes, direct=True)
    del step
    terms = noisy(size.reshape(chain.shape), kernel, chain.n_state_axes)
    del size
    gain = gain.reshape(chain.n_states, -1)
    terms = terms.reshape(chain.n_states, -1)
    for j in range(gain.shape[1]):  # m V, a column at a time (no pair-sized temporary)
        mv = fail[:, j] * v
        gain[:, j] -= mv
        terms[:, j] += 1.0 + np.abs(mv)
    return gain, terms


@numba.njit(cache=True, nogil=True)
def _step_gain(indptr, indices, data, value, n_actions, out, size):  # pragma: no cover
    """out_k = 1 + sum_c lambda_c (V(c) - V(s_k)) and size_k = 1 + sum_c lambda_c
    |V(c) - V(s_k)| for every pair k that steps (0 if it fails; its state s_k =
    k // n_actions)."""
    for k in range(len(indptr) - 1):
        v = value[k // n_actions]
        acc = 0.0
        total = 0.0
        for j in range(indptr[k], indptr[k + 1]):
            t = data[j] * (value[indices[j]] - v)
            acc += t
            total += abs(t)
        steps = indptr[k + 1] > indptr[k]
        out[k] = 1.0 + acc if steps else 0.0
        size[k] = 1.0 + total if steps else 0.0


def expected_steps(chain: GridChain, kernel: NoiseKernel, horizon: float = HORIZON,
                   start: np.ndarray | None = None) -> ExpectedSteps:
    """V(s) = max over policies of E[steps before a fall], and a maximising policy.

    Policy iteration starts from ``start`` (a flat action per state, e.g. the policy of a
    neighbouring noise level; -1 or none: the action most likely to survive one step): on
    R every policy falls surely, so any start converges to the same values."""
    safe = never_failing(chain, kernel)
    order = reach_order(chain, kernel, safe).ravel()
    inf = np.isfinite(order)
    rest = np.flatnonzero(~inf)
    n = chain.n_states
    value = np.zeros(n)
    value[inf] = np.inf
    fail = fail_mass(chain, kernel).reshape(n, -1)
    # one step: the greatest survival probability (the first action of those equal)
    policy = np.argmax(fail <= fail.min(axis=1, keepdims=True) + IMPROVEMENT_TOL, axis=1)
    if start is not None:
        start = np.asarray(start).ravel()
        policy = np.where(start >= 0, start, policy)
    iterations = 0
    residual = error = 0.0
    converged = resolved = True
    # once an iterative evaluation is not certified, the later ones (whose values only grow
    # along policy iteration) go to the LU at once
    iterative = True
    frozen = np.zeros(n, dtype=bool)
    bounded = np.zeros(n, dtype=bool)
    stale = False
    if len(rest):
        known = np.where(inf, 0.0, value)  # R never steps into A or N: their value unused
        active = rest
        for iterations in range(1, MAX_ITERATIONS + 1):  # noqa: B007 (reported)
            known[active], error, iterative, unsolved = _evaluate(
                chain, kernel, policy, active, known[active] if iterations > 1 else None,
                iterative, known)
            # values past CEILING, or that double precision cannot solve: kept as they are
            # (lower bounds: values only grow), their policy too; the others go on
            # against them
            over = (known[active] >= CEILING) | unsolved
            stale = bool(over.any())  # the bound was of a system with the frozen states
            if stale:
                frozen[active[over]] = True
                active = active[~over]
                if not len(active):
                    break
            gain, terms = _advantages(chain, kernel, known, fail)
            if len(active) < n:
                gain, terms = gain[active], terms[active]
            best = gain.max(axis=1)
            better, actions = _improved(gain, terms, policy[active])
            if not better.any():
                break
            if iterations == MAX_ITERATIONS:  # the cap: the values are this policy's
                converged = False
                break
            policy[active[better]] = actions
        if stale and len(active):  # the bound of the rest, against the frozen values
            known[active], error, _, unsolved = _evaluate(chain, kernel, policy, active,
                                                          known[active], iterative, known)
            frozen[active[unsolved]] = True  # the bound is of the others already
            active = active[~unsolved]
            best = _advantages(chain, kernel, known, fail)[0][active].max(axis=1)
        value[rest] = known[rest]
        error = float(error) if len(active) else 0.0
        top = float(np.max(known[active], initial=0.0))
        resolved = bool(error <= RESOLVED_TOL * max(1.0, top))
        if len(active):
            residual = float(np.max(np.abs(best) / np.maximum(known[active], 1.0)))
        if frozen.any():  # below the horizon, a frozen value or one that depends on it
            bounded = (frozen | _reaching(chain, kernel, policy, active, frozen)) & (
                value < horizon)
    policy = np.where(inf, _safe_policy(chain, kernel, safe, order), policy)
    policy[~inf & (value == 0)] = -1  # every action falls at once: no policy to speak of
    capped = value >= horizon
    return ExpectedSteps(np.minimum(value, horizon).reshape(chain.state_shape),
                         capped.reshape(chain.state_shape), safe,
                         inf.reshape(chain.state_shape), policy.reshape(chain.state_shape),
                         float(horizon), iterations, residual, converged, error, resolved,
                         int(frozen.sum()), bounded.reshape(chain.state_shape))


def _improved(gain: np.ndarray, terms: np.ndarray, current: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(the states with an action surely better than ``current``, that action): better
    beyond both gains' rounding (IMPROVEMENT_TOL times their terms); of the actions surely
    better and within the best one's rounding of it, the first (a choice that rounding
    does not make).
    ``terms`` is overwritten."""
    terms *= IMPROVEMENT_TOL
    at = np.arange(len(current)), current
    upper = gain[at] + terms[at]
    lower = np.subtract(gain, terms, out=terms)
    better = lower.max(axis=1) > upper
    floor = lower[better].max(axis=1)
    sure = (gain[better] >= floor[:, None]) & (lower[better] > upper[better, None])
    return better, np.argmax(sure, axis=1)


def _reaching(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray, states: np.ndarray,
              target: np.ndarray) -> np.ndarray:
    """Of ``states``, those that reach ``target`` (bool, all states) with a probability > 0
    under the policy, stepping through ``states`` only."""
    p, _, _ = policy_matrix(chain, kernel, policy, states)
    m = len(states)
    seeds = np.asarray(p @ target.astype(float)).ravel() > 0
    # backwards from a source joined to the seeds: an edge j -> i where i steps to j
    back = scipy.sparse.bmat([[p[:, states].T, None],
                              [scipy.sparse.csr_matrix(seeds.astype(float)[None, :]), None]],
                             format="csr")
    back = scipy.sparse.bmat([[back, scipy.sparse.csr_matrix((m + 1, 1))]], format="csr")
    found = scipy.sparse.csgraph.breadth_first_order(back, m, directed=True,
                                                     return_predecessors=False)
    out = np.zeros(chain.n_states, dtype=bool)
    out[states[found[found < m]]] = True
    return out


def _safe_policy(chain: GridChain, kernel: NoiseKernel, safe: np.ndarray,
                 order: np.ndarray) -> np.ndarray:
    """An action per state of A | N under which it never falls, or reaches N, with a
    probability > 0 (so its expected steps are infinite too): in N an action whose every
    noisy outcome lands in N (the lowest such index), in A (found in round j of
    :func:`reach_order`) the action with the greatest probability of stepping into a state
    of an earlier round."""
    n = chain.n_states
    stays = support(lands_in(chain, safe), kernel, chain.n_state_axes).reshape(n, -1)
    policy = np.argmax(stays, axis=1)
    ahead = np.flatnonzero(np.isfinite(order) & (order > 0))
    if len(ahead):
        # P(a step into a state of an earlier round) for every pair, then per state
        for j in np.unique(order[ahead]):
            here = ahead[order[ahead] == j]
            earlier = (order < j).astype(float)
            q = noisy(chain.ok() * chain.expected(earlier), kernel,
                      chain.n_state_axes).reshape(n, -1)
            policy[here] = np.argmax(q[here], axis=1)
    return policy


def limit_cycle_policy(chain: GridChain, next_state: np.ndarray,
                       state_values: list[np.ndarray]) -> np.ndarray:
    """The action per state whose nominal step returns closest to the state itself (in grid
    spacings): the limit-cycle controller a designer would start from, which ignores the
    noise. -1 where every action falls. ``next_state`` may be read lazily (by rows)."""
    d = len(state_values)
    spacing = np.array([v[1] - v[0] for v in state_values])
    nodes = np.stack(np.meshgrid(*state_values, indexing="ij"), axis=-1)  # (*state, d)
    ok = chain.ok()
    rows = max(1, (1 << 21) // int(np.prod(next_state.shape[1:-1])))
    out = []
    for i in range(0, next_state.shape[0], rows):
        block = np.asarray(next_state[i:i + rows])
        here = nodes[i:i + rows]
        nxt = block.reshape(*here.shape[:-1], -1, d)
        miss = np.linalg.norm((nxt - here[..., None, :]) / spacing, axis=-1)
        miss = np.where(ok[i:i + rows].reshape(miss.shape), miss, np.inf)
        miss = miss.reshape(-1, miss.shape[-1])
        out.append(np.where(np.isfinite(miss.min(axis=1)), np.argmin(miss, axis=1), -1))
    return np.concatenate(out)


def policy_mfpt(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray) -> np.ndarray:
    """E[T | s_0 = s] under a given policy: a flat action index per state (-1: falls at
    once); inf where the policy does not fall with probability 1."""
    policy = np.asarray(policy).ravel()
    n = chain.n_states
    acting = np.flatnonzero(policy >= 0)
    p, fail, _ = policy_matrix(chain, kernel, np.where(policy >= 0, policy, 0), acting)
    # the states from which the policy may never fall: those that can reach a closed set
    # without failure mass; found as the complement of "falls with probability 1"
    certain = _falls_surely(p, fail, acting, n)
    value = np.full(n, np.inf)
    value[policy < 0] = 0.0
    surely = acting[certain[acting]]
    if len(surely):
        value[surely] = _evaluate(chain, kernel, np.where(policy >= 0, policy, 0), surely)[0]
    return value.reshape(chain.state_shape)


def _falls_surely(p: scipy.sparse.csr_matrix, fail: np.ndarray, acting: np.ndarray, n: int
                  ) -> np.ndarray:
    """The states that fall with probability 1 under P (rows: ``acting``): the complement of
    the states that reach, with a probability > 0, a set the chain never leaves and never
    falls from (a non-acting state falls at once)."""
    full = scipy.sparse.csr_matrix((p.data, p.indices, p.indptr), shape=(len(acting), n))
    rows = np.zeros(n, dtype=np.int64)
    rows[acting] = np.arange(len(acting))
    leak = np.ones(n, dtype=bool)
    leak[acting] = fail > 0.0
    # the largest set C: no leak, every successor in C
    keep = ~leak
    while True:
        out = np.zeros(n, dtype=bool)
        sub = full[rows[np.flatnonzero(keep)]]
        if sub.nnz:
            bad = np.asarray((sub.multiply(~keep[None, :])).sum(axis=1)).ravel() > 0
            out[np.flatnonzero(keep)[bad]] = True
        new = keep & ~out
        if np.array_equal(new, keep):
            break
        keep = new
    # reach C backwards
    found = keep.copy()
    while True:
        hits = np.zeros(n, dtype=bool)
        sub = full[rows[acting]]
        hits[acting] = np.asarray(sub.multiply(found[None, :]).sum(axis=1)).ravel() > 0
        new = found | hits
        if np.array_equal(new, found):
            break
        found = new
    return ~found


def metastable(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray,
               value: np.ndarray) -> tuple[float, float]:
    """(lambda, E_q[T]) of a policy on the states it falls from surely (``value`` finite; a
    state without an action, policy -1, falls at once): the largest eigenvalue of P_pi
    there and the mean of ``value`` (its E[T]) under the quasi-stationary distribution;
    E_q[T] = lambda / (1 - lambda) exactly."""
    policy = np.asarray(policy).ravel()
    v = np.asarray(value).ravel()
    states = np.flatnonzero(np.isfinite(v))
    p, _, _ = policy_matrix(chain, kernel, np.where(policy >= 0, policy, 0), states)
    acting = scipy.sparse.diags((policy[states] >= 0).astype(float))
    p = (acting @ p[:, states]).tocsr()
    if len(states) <= 400:
        vals, vecs = np.linalg.eig(p.T.toarray())
    else:
        vals, vecs = scipy.sparse.linalg.eigs(p.T.tocsc(), k=1, which="LR")
    top = int(np.argmax(vals.real))
    q = np.abs(vecs[:, top].real)
    q /= q.sum()
    return float(vals[top].real), float(q @ v[states])
