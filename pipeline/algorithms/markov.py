"""The grid's Markov chain under random action noise (beyond the paper: docs/method.md,
'Stochastic robustness').

A grid pair (s, a) is run with the noisy action a + d, d on the action nodes with weight
w(d): ``uniform`` on the nodes within +-k per axis (the robust sets' box, w = 1/(2k+1) per
axis), or ``gaussian`` N(0, sigma^2) on the nodes within +-4 sigma, normalised over them. A
noisy action outside the action range fails (as a box reaching outside makes a pair
non-robust). Its successor s' = P(s, a + d) is split over the corners c of its state cell by
multilinear interpolation weights lambda_c(s') (a successor on a node, within the
conservative lookup's tolerance, goes to that node only), so

    Pr(s -> c | a) = sum_d w(d) ok(s, a + d) lambda_c(P(s, a + d)),

and the rest, 1 - sum_c Pr(s -> c | a), is the probability of falling (a failing step, or a
successor outside the state grid: both absorbing).

The chain is kept factorised: ``L`` (pairs x states, ``scipy.sparse`` CSR, at most 2^d
entries a row) and the noise kernel along the action axes, a separable correlation; never
their product, which has about (2k+1) times more entries.

Interpolation against the conservative lookup: the lookup asks every corner with a share to
be in a set (worst case); interpolation gives each corner its share (an expectation). Both
have the same support, so a state is certain never to fall under the chain exactly when it is
in S_R of the ``invariant`` mode for the same box (:func:`never_failing`). Interpolation
assumes the quantity is linear in s' inside a cell: a value that is concave there (as the
expected steps near the edge of a set are) is under-estimated (the chord lies below it) by
up to the curvature times the cell width squared / 8, a bias that shrinks with the spacing
squared. A Gaussian with sigma below a quarter of a node keeps no neighbour within 4 sigma:
it is no noise on that axis.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse
from scipy.ndimage import correlate1d, maximum_filter1d, minimum_filter1d
from scipy.signal import fftconvolve

from pipeline.algorithms.lookup import NODE_TOLERANCE, successor_corners

FFT_TAPS = 64  #: kernels wider than this are applied by FFT

#: a Gaussian's nodes reach +-TRUNCATE sigma (the mass beyond, 6e-5, is left out and the
#: weights normalised over the nodes kept)
TRUNCATE = 4.0


@dataclass(frozen=True)
class NoiseKernel:
    """Weights of the noisy actions' node offsets -k..k, one vector per action axis (the
    noise is independent across axes)."""

    weights: tuple[np.ndarray, ...]

    @property
    def half_widths(self) -> tuple[int, ...]:
        return tuple((len(w) - 1) // 2 for w in self.weights)


def uniform_kernel(half_widths: Sequence[int]) -> NoiseKernel:
    """w(d) = 1 / (2k + 1) on the nodes d = -k..k of each action axis."""
    return NoiseKernel(tuple(np.full(2 * k + 1, 1.0 / (2 * k + 1)) for k in half_widths))


def gaussian_kernel(sigma_nodes: Sequence[float]) -> NoiseKernel:
    """w(d) proportional to exp(-d^2 / (2 sigma^2)) on the nodes |d| <= 4 sigma (sigma in
    nodes; sigma = 0: no noise on that axis)."""
    out = []
    for sigma in sigma_nodes:
        if sigma <= 0:
            out.append(np.ones(1))
            continue
        k = int(np.floor(TRUNCATE * sigma + 1e-9))
        d = np.arange(-k, k + 1)
        w = np.exp(-0.5 * (d / sigma) ** 2)
        out.append(w / w.sum())
    return NoiseKernel(tuple(out))


def noisy(x: np.ndarray, kernel: NoiseKernel, n_state: int, direct: bool = False
          ) -> np.ndarray:
    """sum_d w(d) x(..., a + d) over the action axes (from axis ``n_state`` on); zero where a
    noisy action leaves the grid (it fails). A box runs as a running sum and a wide kernel
    by FFT, whose rounding is eps times the largest |x| along the axis; ``direct``: every
    window summed on its own, its rounding eps times its own terms (for sums that cancel)."""
    out = np.asarray(x, dtype=float)
    for j, w in enumerate(kernel.weights):
        if len(w) == 1:
            out = out * w[0]
            continue
        axis = n_state + j
        k = (len(w) - 1) // 2
        if direct and np.all(w == w[0]):  # a box: a running sum carried in double-double
            rows = np.moveaxis(out, axis, -1)
            flat = np.ascontiguousarray(rows).reshape(-1, rows.shape[-1])
            summed = np.empty_like(flat)
            _box_sums(flat, k, summed)
            out = np.moveaxis(summed.reshape(rows.shape) * w[0], -1, axis)
        elif direct:
            out = correlate1d(out, w, axis=axis, mode="constant", cval=0.0)
        elif np.all(w == w[0]):  # a box: a running sum, whatever its width
            pad = [(0, 0)] * out.ndim
            pad[axis] = (k + 1, k)
            c = np.cumsum(np.pad(out, pad), axis=axis)
            hi = np.take(c, np.arange(2 * k + 1, c.shape[axis]), axis=axis)
            lo = np.take(c, np.arange(0, c.shape[axis] - 2 * k - 1), axis=axis)
            out = np.maximum((hi - lo) * w[0], 0.0)  # rounding may leave -1e-16
        elif len(w) > FFT_TAPS:  # a wide kernel: by FFT, O(n log n) instead of O(n k)
            shape = [1] * out.ndim
            shape[axis] = len(w)
            out = np.maximum(fftconvolve(out, w[::-1].reshape(shape), mode="same",
                                         axes=axis), 0.0)
        else:
            out = correlate1d(out, w, axis=axis, mode="constant", cval=0.0)
    return out


@numba.njit(cache=True, nogil=True)
def _box_sums(x, k, out):  # pragma: no cover (compiled)
    """out[i, j] = sum of x[i, j - k .. j + k] (zero off the row), the running sum kept as
    hi + lo by TwoSum: its rounding is eps times the window's own terms, not the row's."""
    n = x.shape[1]
    for i in range(x.shape[0]):
        hi, lo = 0.0, 0.0
        for j in range(min(k, n)):
            t = hi + x[i, j]
            b = t - hi
            lo += (hi - (t - b)) + (x[i, j] - b)
            hi = t
        for j in range(n):
            if j + k < n:
                v = x[i, j + k]
                t = hi + v
                b = t - hi
                lo += (hi - (t - b)) + (v - b)
                hi = t
            if j - k - 1 >= 0:
                v = -x[i, j - k - 1]
                t = hi + v
                b = t - hi
                lo += (hi - (t - b)) + (v - b)
                hi = t
            out[i, j] = hi + lo


def support(x: np.ndarray, kernel: NoiseKernel, n_state: int) -> np.ndarray:
    """AND of bool ``x`` over every noisy action with a weight (False where one leaves the
    grid): the pairs whose every noisy outcome has property x."""
    out = x.view(np.uint8) if x.dtype == bool else x.astype(np.uint8)
    for j, k in enumerate(kernel.half_widths):
        if k > 0:
            out = minimum_filter1d(out, 2 * k + 1, axis=n_state + j, mode="constant", cval=0)
    return out.astype(bool)


def reach(x: np.ndarray, kernel: NoiseKernel, n_state: int) -> np.ndarray:
    """OR of bool ``x`` over the noisy actions on the grid (some noisy outcome has property
    x; a noisy action off the grid has none)."""
    out = x.view(np.uint8) if x.dtype == bool else x.astype(np.uint8)
    for j, k in enumerate(kernel.half_widths):
        if k > 0:
            out = maximum_filter1d(out, 2 * k + 1, axis=n_state + j, mode="constant", cval=0)
    return out.astype(bool)


@dataclass(frozen=True)
class GridChain:
    """The successors of every grid pair as interpolation weights over the state nodes."""

    state_shape: tuple[int, ...]
    action_shape: tuple[int, ...]
    L: scipy.sparse.csr_matrix  #: (pairs, states): lambda_c(s'(s, a)), 0 rows where it fails

    @property
    def n_states(self) -> int:
        return int(np.prod(self.state_shape))

    @property
    def n_state_axes(self) -> int:
        return len(self.state_shape)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.state_shape + self.action_shape

    def expected(self, values: np.ndarray) -> np.ndarray:
        """sum_c lambda_c(s'(s, a)) values(c) for every pair (0 where the step fails)."""
        return (self.L @ np.asarray(values, float).ravel()).reshape(self.shape)

    def ok(self) -> np.ndarray:
        """The pairs whose step neither fails nor leaves the state grid."""
        return (np.diff(self.L.indptr) > 0).reshape(self.shape)


def fail_mass(chain: GridChain, kernel: NoiseKernel) -> np.ndarray:
    """m(s, a) = sum_d w(d) [the noisy pair (s, a + d) fails or leaves the grid], grid shape.

    Summed from the failing weights themselves (per action axis: the noisy sum on the grid,
    :func:`noisy` with every window on its own, plus the weight that falls off it), to the
    rounding of its own terms, not as 1 - sum_c Pr(s -> c | a):
    that difference leaves about 1e-16 of spurious leak on pairs that cannot fail, which
    near a noise threshold outweighs the chain's true leak. 0 exactly where no noisy
    outcome fails."""
    n = chain.n_state_axes
    out = (~chain.ok()).astype(float)
    for j, w in enumerate(kernel.weights):
        k = (len(w) - 1) // 2
        if k == 0:
            continue
        m = out.shape[n + j]
        one_axis = NoiseKernel(tuple(w if i == j else np.ones(1)
                                     for i in range(len(kernel.weights))))
        reach = np.arange(m)[:, None] + np.arange(-k, k + 1)[None, :]
        off = np.where((reach < 0) | (reach >= m), w[None, :], 0.0).sum(axis=1)
        shape = [1] * out.ndim
        shape[n + j] = m
        out = noisy(out, one_axis, n, direct=True) + off.reshape(shape)  # no FFT rounding
    return np.clip(out, 0.0, 1.0)


CHAIN_GROUP = "markov"  #: the subgroup of a store that keeps a chain's L (CSR arrays)

#: grid pairs per block when building the chain (bounds the temporaries to ~100 MB)
BLOCK_PAIRS = 1 << 21


def grid_chain(outcome: np.ndarray, next_state: np.ndarray,
               state_values: list[np.ndarray], ok_code: int = 0) -> GridChain:
    """The chain of a transition map (``outcome`` grid-shaped, ``next_state`` grid shape +
    (d,), either may be a lazily read array) on state axes with nodes ``state_values``,
    built in blocks of state rows."""
    d = len(state_values)
    shape = tuple(outcome.shape)
    state_shape = tuple(len(v) for v in state_values)
    per_row = int(np.prod(shape[1:]))
    step = max(1, BLOCK_PAIRS // per_row)
    blocks = [_chain_rows(np.asarray(outcome[i:i + step]), np.asarray(next_state[i:i + step]),
                          state_values, ok_code) for i in range(0, shape[0], step)]
    L = scipy.sparse.vstack(blocks, format="csr")
    L.sum_duplicates()
    return GridChain(state_shape, shape[d:], L)


def _chain_rows(outcome: np.ndarray, next_state: np.ndarray, state_values: list[np.ndarray],
                ok_code: int) -> scipy.sparse.csr_matrix:
    """L of a block of rows: the interpolation weights of each pair's successor."""
    d = len(state_values)
    n_states = int(np.prod([len(v) for v in state_values]))
    corners = successor_corners(next_state, state_values).reshape(-1, 2**d)
    ok = (outcome.ravel() == ok_code) & (corners[:, 0] < n_states)
    x = next_state.reshape(-1, d)
    # the upper corner's share per axis: 0 on a node (as successor_corners decides it)
    t = np.zeros((x.shape[0], d))
    for k, v in enumerate(state_values):
        spacing = v[1] - v[0]
        with np.errstate(invalid="ignore"):
            u = (x[:, k] - v[0]) / spacing
            nearest = np.rint(u)
            node = v[0] + nearest * spacing
            on_node = np.abs(x[:, k] - node) <= NODE_TOLERANCE * np.maximum(np.abs(node),
                                                                             spacing)
            t[:, k] = np.where(on_node | ~ok, 0.0, u - np.floor(u))
    weights = np.ones((x.shape[0], 2**d))
    for c, pick in enumerate(itertools.product((0, 1), repeat=d)):
        for k, upper in enumerate(pick):
            weights[:, c] *= t[:, k] if upper else 1.0 - t[:, k]
    keep = ok[:, None] & (weights > 0)
    rows = np.broadcast_to(np.arange(x.shape[0], dtype=np.int32)[:, None], keep.shape)[keep]
    return scipy.sparse.csr_matrix((weights[keep], (rows, corners[keep].astype(np.int32))),
                                   shape=(x.shape[0], n_states))  # on a node: summed


def lands_in(chain: GridChain, states: np.ndarray) -> np.ndarray:
    """The pairs that step and whose every corner with a share is in ``states`` (the
    conservative lookup on the chain's support), grid shape."""
    outside = chain.L @ (~np.asarray(states, bool).ravel()).astype(float)
    return (chain.ok().ravel() & (outside == 0)).reshape(chain.shape)


def least_over_cell(chain: GridChain, values: np.ndarray) -> np.ndarray:
    """min of ``values`` over the corners with a share of each pair's successor (0 where the
    pair falls), grid shape."""
    v = np.asarray(values, float).ravel()
    out = np.zeros(chain.L.shape[0])
    ok = np.diff(chain.L.indptr) > 0
    if ok.any():
        out[ok] = np.minimum.reduceat(v[chain.L.indices], chain.L.indptr[:-1][ok])
    return out.reshape(chain.shape)


def never_failing(chain: GridChain, kernel: NoiseKernel) -> np.ndarray:
    """N: the largest set of states with an action whose every noisy outcome steps into N
    (every corner with a share in N). No failure is possible from N, under the best policy;
    it is S_R of the invariant mode for the same box (the lookup's support is the
    interpolation's)."""
    n = chain.n_states
    safe = np.ones(n, dtype=bool)
    while True:
        new = support(lands_in(chain, safe), kernel,
                      chain.n_state_axes).reshape(n, -1).any(axis=1)
        if np.array_equal(new, safe):
            return safe.reshape(chain.state_shape)
        safe = new


def reaching(chain: GridChain, kernel: NoiseKernel, target: np.ndarray) -> np.ndarray:
    """The states from which some policy reaches ``target`` with a probability > 0
    (``target`` included): the least fixed point of adding every state with an action of
    which some noisy outcome has a corner with a share in the set."""
    return np.isfinite(reach_order(chain, kernel, target))


def reach_order(chain: GridChain, kernel: NoiseKernel, target: np.ndarray) -> np.ndarray:
    """The round in which :func:`reaching` adds each state (0: ``target``; inf: never): a
    state of round j has an action with a noisy outcome in a state of an earlier round."""
    n = chain.n_states
    found = np.asarray(target, bool).ravel().copy()
    order = np.where(found, 0.0, np.inf)
    j = 0
    while True:
        j += 1
        hits = (chain.L @ found.astype(float)) > 0
        new = found | reach(hits.reshape(chain.shape), kernel,
                            chain.n_state_axes).reshape(n, -1).any(axis=1)
        if np.array_equal(new, found):
            return order.reshape(chain.state_shape)
        order[new & ~found] = j
        found = new


def chain_from_csr(state_shape: Sequence[int], action_shape: Sequence[int], data: np.ndarray,
                   indices: np.ndarray, indptr: np.ndarray) -> GridChain:
    """A chain from its stored L (CSR arrays)."""
    n_pairs = int(np.prod(state_shape)) * int(np.prod(action_shape))
    L = scipy.sparse.csr_matrix((data, indices, indptr),
                                shape=(n_pairs, int(np.prod(state_shape))))
    return GridChain(tuple(state_shape), tuple(action_shape), L)
