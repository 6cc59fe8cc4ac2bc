"""Edge refinement of a transition map: simulate densely only where the sets' edges are
(the paper's outlook, §VI: "active sampling close to the edge of the viable set").

The dense map simulates P(s, a) at every grid point. The refined map simulates

1. the lattice's skeleton: every grid line through nodes at multiples of ``k`` on all other
   axes (the edges of every coarse block of k nodes per side), and each block's probes (its
   centre and the points a quarter of the way in from its corners);
2. recursively, every block whose skeleton and probes do not share one outcome, or whose
   interpolation error bound exceeds ``max_error`` state spacings, split at its midpoints
   (the children's new edges and probes simulated), down to ``trace_side``;
3. in the mixed blocks left, the outcome's edges, traced (:func:`trace`): the unknown points
   next to a change between known neighbours, along the edge, until nothing is new; then
   each connected region of unknown points whose known neighbours share one
   outcome takes it (its ok points are simulated), any other region is peeled;
4. every filled point whose successor could lie in another cell of the state grid than the
   interpolated one: where its interval [x - e, x + e] holds a grid node on some state axis.

A filled point of a final block carries its block's outcome and, where that is ok, the
interpolated successor (a Coons patch from the block's four simulated edges in 2-D,
multilinear from its corners otherwise) with the error bound e_j = safety max_c |P_j(c) -
I_j(c)| + floor h_j per state axis j (c over the block's simulated probes, h_j the state
spacing). Every kind of failure is an outcome of its own: where one kind meets another, a
thin band of steps that succeed often lies between them (NSLIP's Q_N at 3000 J is one node
wide there), so their edges are followed too.

Exactness. After step 4 every filled successor's interval lies inside one open cell of the
state grid (or wholly outside the grid), so the true successor has the same conservative
lookup corners as the filled one: the successor corners of the refined map are the dense
map's at every point, and so is every set computed from them (Q_V, S_V, every robust set of
both modes, the margins, the thresholds), bit for bit, whatever the noise levels
(docs/method.md, 'Edge refinement'). What is assumed: inside a final block every point has
the outcome its edges and probes share, and inside a traced region the outcome of its
known border (a feature of the outcome map found by no lattice line, no probe and no
traced edge, e.g. an island smaller than a block, is missed), and the successor's
interpolation error is within the bound measured at the probes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from pipeline.algorithms.lookup import NODE_TOLERANCE
from pipeline.stages.transition.trace import trace

VERSION = "3"  #: bump when the refined map's content for the same settings changes (3: the
# mixed blocks of trace_side traced, not split)
NODE_SLACK = 1e-9  #: in spacings: an interval this close to a node counts as holding it

#: ``transition.refine: null`` (the default): this k on grids with at least AUTO_MIN_NODES
#: nodes on every axis, the dense map below. 64: of the k measured (BENCHMARKS.md, 'Edge
#: refinement'), 128 simulates 1 % of the points fewer at 4000^2 but doubles the size of
#: the outcome islands the refinement may miss; 32 simulates more. 1600: above the paper's
#: 800 grid, whose published comparisons (REPRODUCTION.md) were measured on dense maps, and
#: where it saves 9x the points
AUTO_K = 64
AUTO_MIN_NODES = 1600


def auto_k(shape: tuple[int, ...]) -> int:
    """The automatic refinement of a grid of ``shape``: AUTO_K if every axis has at least
    AUTO_MIN_NODES nodes, else 0 (dense)."""
    return AUTO_K if min(shape) >= AUTO_MIN_NODES else 0


#: flat indices -> (next_state (m, n_state), outcome (m,)): the model at those grid points
Simulate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class RefineSettings:
    """The refinement's parameters (``transition.refine*`` in the config)."""

    k: int  #: coarse lattice spacing in nodes (a power of two >= 2)
    safety: float = 2.0  #: error bound = safety x the error measured at a block's centre
    max_error: float = 0.05  #: split a block whose bound exceeds this many state spacings
    floor: float = 1e-3  #: the bound's floor, in state spacings (the integrator's noise)
    #: a mixed block of at most this many spacings per axis is traced (step 3), not split:
    #: its children's edges alone would hold a large share of it (4-D: 11 % of an 8-block,
    #: 47 % of a 4-block; 2-D: 55 % of an 8-block); BENCHMARKS.md, 'Edge refinement in 4-D'
    trace_side: int = 8

    def __post_init__(self) -> None:
        if self.k < 2 or self.k & (self.k - 1):
            raise ValueError(f"refine: k must be a power of two >= 2 (got {self.k})")


@dataclass
class RefinedMap:
    next_state: np.ndarray  #: grid shape + (d,)
    outcome: np.ndarray  #: int8, grid shape
    simulated: np.ndarray  #: bool, grid shape
    fill_error: np.ndarray  #: float32 (rounded up), grid shape + (d,): e at filled ok points
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass
class _State:
    """The driver's view of the map while it is refined."""

    next_state: np.ndarray
    outcome: np.ndarray
    simulated: np.ndarray
    simulate: Simulate
    counts: dict[str, int] = field(default_factory=dict)

    def ensure(self, flat: np.ndarray, phase: str) -> None:
        """Simulate the points of ``flat`` not simulated yet (``phase``: for the counts)."""
        flat = np.unique(flat)
        flat = flat[~self.simulated.ravel()[flat]]
        self.counts[phase] = self.counts.get(phase, 0) + len(flat)
        if not len(flat):
            return
        nxt, out = self.simulate(flat)
        d = self.next_state.shape[-1]
        self.next_state.reshape(-1, d)[flat] = nxt
        self.outcome.ravel()[flat] = out
        self.simulated.ravel()[flat] = True


def lattice(n: int, k: int) -> np.ndarray:
    """The coarse nodes of an axis of n nodes: every k-th, and the last."""
    return np.unique(np.r_[np.arange(0, n, k), n - 1])


def coarse_blocks(shape: tuple[int, ...], k: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corner indices (B, D) of the boxes between consecutive lattice nodes."""
    edges = [lattice(n, k) for n in shape]
    lo = np.array(list(itertools.product(*(e[:-1] for e in edges))), dtype=np.int64)
    hi = np.array(list(itertools.product(*(e[1:] for e in edges))), dtype=np.int64)
    return lo.reshape(-1, len(shape)), hi.reshape(-1, len(shape))


def lattice_skeleton(shape: tuple[int, ...], k: int) -> np.ndarray:
    """Flat indices of every grid line through lattice nodes on all other axes."""
    mask = np.zeros(shape, dtype=bool)
    edges = [lattice(n, k) for n in shape]
    for j in range(len(shape)):
        mask[np.ix_(*(np.arange(n) if i == j else edges[i] for i, n in enumerate(shape)))] = True
    return np.flatnonzero(mask)


def _segments(shape: tuple[int, ...], start: np.ndarray, axis: int,
              length: np.ndarray) -> np.ndarray:
    """Flat indices of the segments start + t e_axis, t = 0 .. length - 1 (start: (B, D))."""
    total = int(length.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64)
    owner = np.repeat(np.arange(len(start)), length)
    t = np.arange(total) - np.repeat(np.cumsum(length) - length, length)
    idx = start[owner].copy()
    idx[:, axis] += t
    return np.ravel_multi_index(tuple(idx.T), shape)


def children(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The blocks' halves along every axis of at least 2 spacings (2^D' children each)."""
    mid = (lo + hi) // 2
    split = hi - lo >= 2
    los, his = [], []
    for pick in itertools.product((0, 1), repeat=lo.shape[1]):
        p = np.array(pick, dtype=bool)
        keep = np.all(split | ~p, axis=1)  # the upper half only along split axes
        c_lo = np.where(p, mid, lo)
        c_hi = np.where(p, hi, np.where(split, mid, hi))
        los.append(c_lo[keep])
        his.append(c_hi[keep])
    return np.concatenate(los), np.concatenate(his)


def _edge_families(shape: tuple[int, ...], lo: np.ndarray, hi: np.ndarray
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per family of parallel block edges (D 2^(D-1) of them): the flat indices of its
    segments, block after block, and each segment's length (>= 2: blocks are never flat)."""
    D = lo.shape[1]
    out = []
    for j in range(D):
        for pick in itertools.product((0, 1), repeat=D - 1):
            start = lo.copy()
            for i, p in zip([i for i in range(D) if i != j], pick, strict=True):
                if p:
                    start[:, i] = hi[:, i]
            length = hi[:, j] - lo[:, j] + 1
            out.append((_segments(shape, start, j, length), length))
    return out


def uniform(outcome: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per block: its skeleton (every edge, all simulated) and its probes share one outcome."""
    code = outcome[tuple(lo.T)]
    same = np.ones(len(lo), dtype=bool)
    flat = outcome.ravel()
    for index, length in _edge_families(outcome.shape, lo, hi):
        values, first = flat[index], np.cumsum(length) - length
        same &= ((np.minimum.reduceat(values, first) == code)
                 & (np.maximum.reduceat(values, first) == code))
    at = probes(lo, hi)
    return same & np.all(outcome[tuple(np.moveaxis(at, 2, 0))] == code[:, None], axis=1)


def interpolate(values: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                offset: np.ndarray) -> np.ndarray:
    """The successor at ``lo + offset`` (per point: its block (lo, hi)) from the block's
    simulated values: a Coons patch from its four edges in 2-D, multilinear from its
    corners otherwise. ``values``: grid shape + (d,); returns (m, d)."""
    D = lo.shape[1]
    size = np.maximum(hi - lo, 1)
    u = offset / size  # local coordinates in [0, 1]
    if D == 2:
        x = lo + offset  # the point itself
        i0, j0, i1, j1 = lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]
        xi, yj = x[:, 0], x[:, 1]
        uu, vv = u[:, :1], u[:, 1:]
        edges = ((1 - uu) * values[i0, yj] + uu * values[i1, yj]
                 + (1 - vv) * values[xi, j0] + vv * values[xi, j1])
        corners = ((1 - uu) * (1 - vv) * values[i0, j0] + uu * (1 - vv) * values[i1, j0]
                   + (1 - uu) * vv * values[i0, j1] + uu * vv * values[i1, j1])
        return edges - corners
    out = np.zeros((len(lo), values.shape[-1]))
    for pick in itertools.product((0, 1), repeat=D):
        p = np.array(pick, dtype=bool)
        w = np.prod(np.where(p, u, 1 - u), axis=1)
        out += w[:, None] * values[tuple(np.where(p, hi, lo).T)]
    return out


def _own_points(shape: tuple[int, ...], lo: np.ndarray, hi: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """(block, offset): every point a block owns (half-open boxes, the grid's last node
    included), as its block's row and its offset from lo (m, D)."""
    last = np.array(shape) - 1
    extent = hi - lo + (hi == last)  # points owned per axis
    kinds, which = np.unique(extent, axis=0, return_inverse=True)
    owners, offsets = [], []
    for g, kind in enumerate(kinds):  # few shapes (halvings of k): one template each
        blocks = np.flatnonzero(which.ravel() == g)
        template = np.indices(kind).reshape(len(kind), -1).T
        owners.append(np.repeat(blocks, len(template)))
        offsets.append(np.tile(template, (len(blocks), 1)))
    return np.concatenate(owners), np.concatenate(offsets)


@dataclass
class _Blocks:
    lo: np.ndarray
    hi: np.ndarray
    error: np.ndarray  #: (B, d) bound of a final ok block; NaN for a failing one


def probes(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Each block's probe points (B, 1 + 2^D, D): its centre and the points a quarter of the
    way in from each corner; simulated, they test the outcome and the interpolation."""
    size = hi - lo
    picks = [size // 2] + [np.where(np.array(p, dtype=bool), (3 * size) // 4, size // 4)
                           for p in itertools.product((0, 1), repeat=lo.shape[1])]
    return lo[:, None, :] + np.stack(picks, axis=1)


def _probe_flat(shape: tuple[int, ...], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.ravel_multi_index(tuple(probes(lo, hi).reshape(-1, lo.shape[1]).T), shape)


def _error_bound(st: _State, lo: np.ndarray, hi: np.ndarray, spacing: np.ndarray,
                 settings: RefineSettings) -> np.ndarray:
    """e = safety max_p |P(p) - I(p)| + floor h over each block's probes p, per state axis
    (B, d)."""
    at = probes(lo, hi)
    B, n, D = at.shape
    flat = at.reshape(-1, D)
    exact = st.next_state[tuple(flat.T)]
    approx = interpolate(st.next_state, np.repeat(lo, n, axis=0), np.repeat(hi, n, axis=0),
                         flat - np.repeat(lo, n, axis=0))
    worst = np.abs(exact - approx).reshape(B, n, -1).max(axis=1)
    return settings.safety * worst + settings.floor * spacing


def _refine_blocks(st: _State, shape: tuple[int, ...], spacing: np.ndarray,
                   settings: RefineSettings
                   ) -> tuple[_Blocks, tuple[np.ndarray, np.ndarray], int]:
    """Steps 1 and 2: the final blocks (those with points to fill), the mixed blocks left to
    trace (lo, hi) and the levels taken."""
    lo, hi = coarse_blocks(shape, settings.k)
    st.ensure(np.r_[lattice_skeleton(shape, settings.k), _probe_flat(shape, lo, hi)],
              "lattice")
    empty = np.empty((0, len(shape)), np.int64)
    final = _Blocks(empty, empty, np.empty((0, len(spacing))))
    traced = (empty, empty)
    levels = 0
    while len(lo):
        levels += 1
        same = uniform(st.outcome, lo, hi)
        ok = same & (st.outcome[tuple(lo.T)] == 0)
        error = np.full((len(lo), len(spacing)), np.nan)
        if ok.any():
            error[ok] = _error_bound(st, lo[ok], hi[ok], spacing, settings)
        small = np.all(error <= settings.max_error * spacing, axis=1)
        done = same & (~ok | small)
        # points off the skeleton need two axes of >= 2 spacings; else all are simulated
        fillable = np.sum(hi - lo >= 2, axis=1) >= 2
        keep = done & fillable
        final = _Blocks(np.r_[final.lo, lo[keep]], np.r_[final.hi, hi[keep]],
                        np.r_[final.error, error[keep]])
        small_block = np.max(hi - lo, axis=1) <= settings.trace_side
        trace = ~done & fillable & small_block
        traced = (np.r_[traced[0], lo[trace]], np.r_[traced[1], hi[trace]])
        split = ~done & fillable & ~small_block
        lo, hi = children(lo[split], hi[split])
        st.ensure(np.r_[_edges(shape, lo, hi), _probe_flat(shape, lo, hi)], f"level {levels}")
    return final, traced, levels


def _edges(shape: tuple[int, ...], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Flat indices of every edge of the blocks (lo, hi) (the unsimulated ones are new)."""
    return np.concatenate([index for index, _ in _edge_families(shape, lo, hi)])


def fill(st: _State, shape: tuple[int, ...], blocks: _Blocks,
         batch: int = 1 << 21) -> np.ndarray:
    """Fill every unsimulated point of the final blocks: their outcome, and where ok the
    interpolated successor; returns the bound e per point (grid shape + (d,))."""
    d = st.next_state.shape[-1]
    bound = np.zeros((*shape, d))
    if len(shape) == 2:  # the compiled Coons fill: no per-point index arrays
        _fill_2d(st.next_state, st.outcome, st.simulated, blocks.lo, blocks.hi,
                 blocks.error, bound)
        return bound
    last = np.array(shape) - 1
    ends = np.cumsum(np.prod(blocks.hi - blocks.lo + (blocks.hi == last), axis=1))
    start = 0
    while start < len(ends):  # batches of ~``batch`` points: bounded index arrays
        before = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, before + batch, side="right")))
        lo, hi = blocks.lo[start:stop], blocks.hi[start:stop]
        err = blocks.error[start:stop]
        start = stop
        owner, offset = _own_points(shape, lo, hi)
        flat = np.ravel_multi_index(tuple((lo[owner] + offset).T), shape)
        todo = ~st.simulated.ravel()[flat]
        owner, offset, flat = owner[todo], offset[todo], flat[todo]
        code = st.outcome[tuple(lo.T)][owner]
        st.outcome.ravel()[flat] = code
        ok = code == 0
        values = np.full((len(flat), d), np.nan)
        if ok.any():
            values[ok] = interpolate(st.next_state, lo[owner[ok]], hi[owner[ok]], offset[ok])
            bound.reshape(-1, d)[flat[ok]] = err[owner[ok]]
        st.next_state.reshape(-1, d)[flat] = values
    return bound


@numba.njit(cache=True, nogil=True)
def _fill_2d(values: np.ndarray, outcome: np.ndarray, simulated: np.ndarray, lo: np.ndarray,
             hi: np.ndarray, err: np.ndarray, bound: np.ndarray) -> None:
    """:func:`fill` in 2-D, block by block: the same Coons patch as :func:`interpolate`."""
    n0, n1, d = values.shape
    for b in range(lo.shape[0]):
        i0, j0, i1, j1 = lo[b, 0], lo[b, 1], hi[b, 0], hi[b, 1]
        code = outcome[i0, j0]
        s0, s1 = max(i1 - i0, 1), max(j1 - j0, 1)
        for i in range(i0, i1 + (1 if i1 == n0 - 1 else 0)):  # the points the block owns
            u = (i - i0) / s0
            for j in range(j0, j1 + (1 if j1 == n1 - 1 else 0)):
                if simulated[i, j]:
                    continue
                outcome[i, j] = code
                if code != 0:
                    for c in range(d):
                        values[i, j, c] = np.nan
                    continue
                v = (j - j0) / s1
                for c in range(d):
                    edges = ((1 - u) * values[i0, j, c] + u * values[i1, j, c]
                             + (1 - v) * values[i, j0, c] + v * values[i, j1, c])
                    corners = ((1 - u) * (1 - v) * values[i0, j0, c]
                               + u * (1 - v) * values[i1, j0, c]
                               + (1 - u) * v * values[i0, j1, c] + u * v * values[i1, j1, c])
                    values[i, j, c] = edges - corners
                    bound[i, j, c] = err[b, c]


def trace_blocks(st: _State, shape: tuple[int, ...], lo: np.ndarray, hi: np.ndarray) -> None:
    """:func:`trace` through the unsimulated points the blocks (lo, hi) own."""
    if not len(lo):
        return
    owner, offset = _own_points(shape, lo, hi)
    unknown = np.zeros(shape, dtype=bool)
    unknown[tuple((lo[owner] + offset).T)] = True
    trace(st.outcome, unknown & ~st.simulated, st.ensure)


def crossing_points(next_state: np.ndarray, bound: np.ndarray, candidates: np.ndarray,
                    state_values: list[np.ndarray]) -> np.ndarray:
    """The candidates (flat indices of filled ok points) whose interval x +- e holds a grid
    node on some state axis: the true successor's cell (or its node) could differ from the
    filled one's there."""
    d = len(state_values)
    x = next_state.reshape(-1, d)[candidates]
    e = bound.reshape(-1, d)[candidates]
    holds = np.zeros(len(x), dtype=bool)
    for j, v in enumerate(state_values):
        h = v[1] - v[0]
        u = (x[:, j] - v[0]) / h
        # beyond the lookup's own on-node tolerance (relative to the node's value), so a true
        # successor the lookup would put on a node is always inside a widened interval
        slack = NODE_SLACK + 2 * NODE_TOLERANCE * max(np.abs(v).max(), h) / h
        first = np.maximum(np.ceil(u - e[:, j] / h - slack), 0)
        last = np.minimum(np.floor(u + e[:, j] / h + slack), len(v) - 1)
        holds |= first <= last  # a node of the grid inside (NaN compares False)
    return candidates[holds]


def refine_region(shape: tuple[int, ...], state_values: list[np.ndarray], simulate: Simulate,
                  settings: RefineSettings,
                  start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                  ) -> RefinedMap:
    """Steps 1-4 of the module doc on a box of the grid (``shape``; the coarse lattice from
    its first node, so a box of whole coarse blocks refines exactly as the whole grid does
    there). ``start``: (next_state, outcome, simulated) of points simulated before."""
    d = len(state_values)
    if start is None:
        start = (np.full((*shape, d), np.nan), np.full(shape, -1, dtype=np.int8),
                 np.zeros(shape, dtype=bool))
    st = _State(*(np.array(a) for a in start), simulate=simulate)
    spacing = np.array([v[1] - v[0] for v in state_values])
    blocks, traced, levels = _refine_blocks(st, shape, spacing, settings)
    bound = fill(st, shape, blocks)
    trace_blocks(st, shape, *traced)
    filled_ok = np.flatnonzero(~st.simulated.ravel() & (st.outcome.ravel() == 0))
    st.ensure(crossing_points(st.next_state, bound, filled_ok, state_values), "cell")
    bound.reshape(-1, d)[st.simulated.ravel()] = 0
    stats = {"points": math.prod(shape), "simulated": int(st.simulated.sum()),
             "levels": levels, "final_blocks": len(blocks.lo),
             "simulated_by_phase": dict(st.counts)}
    stats["fraction_simulated"] = stats["simulated"] / stats["points"]
    # stored as float32, rounded up: the stored bound never understates the one used
    stored = np.nextafter(bound.astype(np.float32), np.float32(np.inf), where=bound > 0,
                          out=bound.astype(np.float32))
    return RefinedMap(st.next_state, st.outcome, st.simulated, stored, stats)


#: the whole grid in one piece (the pipeline refines chunk by chunk, the same way)
refine_map = refine_region
