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

A policy's evaluation on a large state grid is first tried iteratively (BiCGSTAB, then
GMRES, from the previous policy's values) and kept only if its error is certified small:
a = I - P_pi is an M-matrix (P_pi >= 0 substochastic, every state of R falling surely), so
a^-1 >= 0 and a^-1 1 = 1 + V - a^-1 m <= 1 + V (m >= 0 the mass stepping to states that fall
at once), hence |x - V|_inf <= (1 + max V) |r - a x|_inf, computed from x alone (the
residual summed in double-double). Near a noise threshold V reaches 1e12 steps and so does
the condition of a: the iterative solves rarely pass there, and a sparse LU by blocks solves it
(:func:`block_triangular_solve`); the last evaluation's bound is reported (``error``), and a
level whose bound is not within ITERATIVE_TOL of max V is not resolved in double precision.

Values are reported capped at ``horizon`` (default 10^4 steps): V >= horizon (and V = inf)
reads "at least the horizon", flagged where the cap binds.

For one policy, E[T] is the same solve with the policy fixed (:func:`policy_mfpt`); its
metastable view: the largest eigenvalue lambda of P_pi on the states that fall with
probability 1, whose eigenvector is the quasi-stationary distribution q. Started in q, T is
geometric: E_q[T] = sum_s q(s) V_pi(s) = lambda / (1 - lambda) (the steps taken before the
fall) -- the check :func:`metastable` returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

from pipeline.algorithms.markov import (
    GridChain,
    NoiseKernel,
    lands_in,
    never_failing,
    noisy,
    reach_order,
    support,
)

HORIZON = 10_000  #: the cap of reported values [steps]
MAX_ITERATIONS = 200  #: of policy iteration (it stops when no action changes)
DIRECT_STATES = 20_000  #: policy evaluations of up to this many states: one sparse LU
#: an iterative evaluation is kept if its certified error is at most this times max(1, max V)
ITERATIVE_TOL = 1e-9
BICGSTAB_ITERATIONS = 300  #: tried first (the cheapest per iteration), then GMRES
RESTART = 100  #: GMRES's restart length (the error bound is checked after every cycle)
ITERATIVE_CYCLES = 10  #: GMRES restart cycles before the evaluation falls back to LU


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
    #: error <= ITERATIVE_TOL max(1, max V) (V uncapped): the values are resolved
    resolved: bool = True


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
                  states: np.ndarray) -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """P_pi (states x all states) and r_pi (the probability a step does not fail) of the
    flat action ``policy[s]`` at each of ``states``."""
    offsets, w = _offsets(kernel)
    pairs, inside = _pair_index(chain, states, policy[states], offsets)
    weight = np.where(inside, w[None, :], 0.0)  # a noisy action off the grid fails
    # rows of L for every (state, offset), scaled by its weight, summed per state
    select = scipy.sparse.csr_matrix(
        (weight.ravel(), (np.repeat(np.arange(len(states)), len(w)), pairs.ravel())),
        shape=(len(states), chain.L.shape[0]))
    p = (select @ chain.L).tocsr()
    return p, np.asarray(p.sum(axis=1)).ravel()


def _evaluate(chain: GridChain, kernel: NoiseKernel, policy: np.ndarray,
              states: np.ndarray, guess: np.ndarray | None = None, iterative: bool = True
              ) -> tuple[np.ndarray, float, bool]:
    """(E[T] on ``states``, its :func:`error_bound`, whether an iterative solve was certified):
    ``states`` closed under the policy, falling with probability 1; ``guess``: a start for an
    iterative solve (e.g. the previous policy's values), tried if ``iterative``."""
    p, r = policy_matrix(chain, kernel, policy, states)
    p = p[:, states] if len(states) < chain.n_states else p
    a = (scipy.sparse.identity(len(states), format="csr") - p).tocsr()
    x, iterated = solve(a, r, guess, iterative)
    return x, error_bound(a, r, x), iterated


def solve(a: scipy.sparse.csr_matrix, r: np.ndarray, guess: np.ndarray | None = None,
          iterative: bool = True) -> tuple[np.ndarray, bool]:
    """(x with a x = r, whether x is a certified iterative solution), a = I - P_pi (P_pi
    substochastic, every state falling surely).

    Up to DIRECT_STATES unknowns one sparse LU; beyond, if ``iterative``, BiCGSTAB / GMRES
    when its error is certified (:func:`certified_iterative_solve`), else block by block
    (:func:`block_triangular_solve`)."""
    if a.shape[0] <= DIRECT_STATES:
        return np.atleast_1d(scipy.sparse.linalg.spsolve(a.tocsc(), r)), False
    x = certified_iterative_solve(a, r, guess) if iterative else None
    return (x, True) if x is not None else (block_triangular_solve(a, r), False)


def error_bound(a: scipy.sparse.csr_matrix, r: np.ndarray, x: np.ndarray) -> float:
    """A bound on |x - a^-1 r|_inf for a = I - P (P >= 0 substochastic, a^-1 r = V >= 0):
    e <= (1 + max V) b with b >= |r - a x|_inf and max V <= max x + e, so
    e <= (1 + max x) b / (1 - b) (inf if b >= 1). b is the residual of
    :func:`accurate_residual` plus its own rounding, 2 eps |res| + gamma_2k^2 (|r| + |a| |x|)
    (k nonzeros in a row; Ogita, Rump and Oishi's bound for Dot2)."""
    if not len(x):
        return 0.0
    eps = np.finfo(float).eps
    k = 2 * (int(np.max(np.diff(a.indptr))) + 1)
    gamma = k * eps / (1.0 - k * eps)
    res = np.abs(accurate_residual(a, r, x))
    b = float(np.max((1.0 + 2.0 * eps) * res + gamma * gamma * (np.abs(r) + abs(a) @ np.abs(x))))
    return (1.0 + float(np.max(x, initial=0.0))) * b / (1.0 - b) if b < 1.0 else np.inf


def certified_iterative_solve(a: scipy.sparse.csr_matrix, r: np.ndarray,
                              guess: np.ndarray | None = None) -> np.ndarray | None:
    """x with a x = r by Jacobi-preconditioned BiCGSTAB, then GMRES(RESTART), from ``guess``
    (or 0), once its :func:`error_bound` is at most ITERATIVE_TOL max(1, max x) (checked after
    BiCGSTAB and after every GMRES restart cycle, ITERATIVE_CYCLES at most); else None."""
    x = np.zeros(len(r)) if guess is None else np.where(np.isfinite(guess), guess, 0.0)
    jacobi = scipy.sparse.diags(1.0 / a.diagonal())

    def certified(x: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(x))) and error_bound(a, r, x) <= ITERATIVE_TOL * max(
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


def block_triangular_solve(a: scipy.sparse.csr_matrix, r: np.ndarray) -> np.ndarray:
    """x with a x = r by the strongly connected components of a's graph, successors first.

    Ordered by components, a is block triangular: a component's unknowns depend on its own
    and on those of the components it steps into. Components are solved level by level
    (a level: those whose successors are all solved), a single state by one division, a
    larger component by sparse LU of its own block, the solved values on the right. A policy
    on a 2-D state grid is mostly transient (on the lander's 301 x 241 states: one component
    of about 40,000 states and 33,000 single ones), and LU's fill-in grows faster than the
    block (BENCHMARKS.md, 'Stochastic robustness on a 2-D state')."""
    a = a.tocsr()
    n = a.shape[0]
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
    x = np.zeros(n)
    level = np.flatnonzero(waiting == 0)
    while len(level):
        single = level[size[level] == 1]
        if len(single):
            s = members[start[single]]
            x[s] = (r[s] - a[s] @ x) / diagonal[s]  # x[s] is still 0: the sum skips it
        for c in level[size[level] > 1]:
            idx = members[start[c]:start[c + 1]]
            rows = a[idx]
            x[idx] = scipy.sparse.linalg.spsolve(rows[:, idx].tocsc(), r[idx] - rows @ x)
        # the predecessors of this level: each loses one unsolved successor per component
        before = pred[level]
        np.subtract.at(waiting, before.indices, 1)
        touched = np.unique(before.indices)
        level = touched[waiting[touched] == 0]
    return x


def accurate_residual(a: scipy.sparse.csr_matrix, r: np.ndarray, x: np.ndarray
                      ) -> np.ndarray:
    """r - a x, every row summed in double-double (Ogita, Rump and Oishi's Dot2): as
    accurate as if computed in twice the working precision, then rounded."""
    a = a.tocsr()
    out = np.empty(len(r))
    _residual_dot2(a.indptr, a.indices, a.data, np.ascontiguousarray(x, dtype=float),
                   np.ascontiguousarray(r, dtype=float), out)
    return out


@numba.njit(cache=True, nogil=True)
def _residual_dot2(indptr, indices, data, x, r, out):  # pragma: no cover (compiled)
    """out_i = r_i - sum_j a_ij x_j with TwoSum / TwoProduct (Dekker's split) error terms."""
    split = 134217729.0  # 2^27 + 1
    for i in range(len(r)):
        hi, lo = r[i], 0.0
        for j in range(indptr[i], indptr[i + 1]):
            u, v = -data[j], x[indices[j]]
            p = u * v
            cu = split * u
            uh = cu - (cu - u)
            ul = u - uh
            cv = split * v
            vh = cv - (cv - v)
            vl = v - vh
            pe = ((uh * vh - p) + uh * vl + ul * vh) + ul * vl
            t = hi + p
            bb = t - hi
            lo += ((hi - (t - bb)) + (p - bb)) + pe
            hi = t
        out[i] = hi + lo


def _q_values(chain: GridChain, kernel: NoiseKernel, value: np.ndarray) -> np.ndarray:
    """Q(s, a) = sum_d w(d) ok(s, a + d) (1 + E_lambda V) for every pair (V: all states)."""
    step = chain.ok() * (1.0 + chain.expected(value))
    return noisy(step, kernel, chain.n_state_axes).reshape(chain.n_states, -1)


def expected_steps(chain: GridChain, kernel: NoiseKernel, horizon: float = HORIZON
                   ) -> ExpectedSteps:
    """V(s) = max over policies of E[steps before a fall], and a maximising policy."""
    safe = never_failing(chain, kernel)
    order = reach_order(chain, kernel, safe).ravel()
    inf = np.isfinite(order)
    rest = np.flatnonzero(~inf)
    n = chain.n_states
    value = np.zeros(n)
    value[inf] = np.inf
    q = _q_values(chain, kernel, np.zeros(n))  # one step: the survival probability
    policy = np.argmax(q, axis=1)
    iterations = 0
    residual = error = 0.0
    converged = resolved = True
    # once an iterative evaluation is not certified, the later ones (whose values only grow
    # along policy iteration) go to the LU at once
    iterative = True
    if len(rest):
        known = np.where(inf, 0.0, value)  # R never steps into A or N: their value unused
        for iterations in range(1, MAX_ITERATIONS + 1):  # noqa: B007 (reported)
            known[rest], error, iterative = _evaluate(
                chain, kernel, policy, rest, known[rest] if iterations > 1 else None, iterative)
            q = _q_values(chain, kernel, known)[rest]
            best = q.max(axis=1)
            current = q[np.arange(len(rest)), policy[rest]]
            # keep an action unless another is better by more than rounding
            better = best > current + 1e-12 * np.maximum(best, 1.0)
            if not better.any():
                break
            if iterations == MAX_ITERATIONS:  # the cap: the values are this policy's
                converged = False
                break
            policy[rest[better]] = np.argmax(q[better], axis=1)
        value[rest] = known[rest]
        resolved = error <= ITERATIVE_TOL * max(1.0, float(np.max(known[rest])))
        residual = float(np.max(np.abs(best - known[rest]) / np.maximum(known[rest], 1.0)))
    policy = np.where(inf, _safe_policy(chain, kernel, safe, order), policy)
    policy[~inf & (value == 0)] = -1  # every action falls at once: no policy to speak of
    capped = value >= horizon
    return ExpectedSteps(np.minimum(value, horizon).reshape(chain.state_shape),
                         capped.reshape(chain.state_shape), safe,
                         inf.reshape(chain.state_shape), policy.reshape(chain.state_shape),
                         float(horizon), iterations, residual, converged, error, resolved)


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
    p, _ = policy_matrix(chain, kernel, np.where(policy >= 0, policy, 0), acting)
    # the states from which the policy may never fall: those that can reach a closed set
    # without failure mass; found as the complement of "falls with probability 1"
    certain = _falls_surely(p, acting, n)
    value = np.full(n, np.inf)
    value[policy < 0] = 0.0
    surely = acting[certain[acting]]
    if len(surely):
        value[surely] = _evaluate(chain, kernel, np.where(policy >= 0, policy, 0), surely)[0]
    return value.reshape(chain.state_shape)


def _falls_surely(p: scipy.sparse.csr_matrix, acting: np.ndarray, n: int) -> np.ndarray:
    """The states that fall with probability 1 under P (rows: ``acting``): the complement of
    the states that reach, with a probability > 0, a set the chain never leaves and never
    falls from (a non-acting state falls at once)."""
    full = scipy.sparse.csr_matrix((p.data, p.indices, p.indptr), shape=(len(acting), n))
    rows = np.zeros(n, dtype=np.int64)
    rows[acting] = np.arange(len(acting))
    leak = np.ones(n, dtype=bool)
    leak[acting] = np.asarray(full.sum(axis=1)).ravel() < 1.0 - 1e-12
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
    p, _ = policy_matrix(chain, kernel, np.where(policy >= 0, policy, 0), states)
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
