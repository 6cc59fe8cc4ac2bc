"""Robustness margin: the robust sets of every noise level at once, and the noise threshold.

For noise boxes of m action nodes per side on every action axis (paper §IV-A), the margin of a
state is K(s) = max{m : s in S_R(m)} (-1 off S_V). It is the greatest fixed point, from
K = floor((n_a - 1) / 2) on S_V, of

    K(s) <- min(K(s), best(s; K)),   v(s, a) = min over the corners c of P(s, a) of K(c)
                                               ((s, a) in Q_V; -1 off Q_V),
    invariant:  best = max over action boxes B inside the grid of min(min_B v, half-width(B))
    one_step:   best = max over a of min(v(s, a), w(s, a)),

w(s, a) the largest m whose box around a lies in Q_V (:func:`erosion_depth`). Then
S_R(m) = {K* >= m} exactly: {K* >= m} maps into itself under level m's operator, so it lies
below S_R(m); and max{m : s in S_R(m)} is a post-fixed point of the K operator, so it lies
below K*. Every update min(K, best(K)) keeps K above K* (best is monotone), in any order,
which is what lets blocks update in place and between exchanges. Each level is then one pass,
Q_R(m) = F_m(S_R(m)) (:func:`robust_from_margin`), and the noise threshold of a mode, the
largest m with Q_R(m) non-empty, is max K* (a bisection over m, with one fixed point per step,
finds the same m; docs/method.md, 'Robustness margin and noise threshold').

One action axis (SLIP, NSLIP): a block holds only its Q_V pairs, row by row, with the pairs
that look up each state (a counting sort), and finds its rows' K level by level, m = 0, 1,
...: S_R(m + 1) starts from S_R(m) (valid: it contains S_R(m + 1)), so each state leaves S
once and each pair turns bad once; a row is re-evaluated only when a bad pair falls inside
its witness (the run or pair that achieved its best). Blocks group the map's row blocks up
to ``points`` viable pairs, so a map whose Q_V fits one block is solved in one task.
Several action axes (the monoped's small grids): sweeps over the grid blocks, the box
condition by erosion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from pipeline.algorithms.blocks import (
    Executor,
    LocalExecutor,
    greatest_fixed_point,
    project,
    state_set,
)
from pipeline.stages.robust.algorithm import MODES, Mode, erode, robust_start, robust_step


@dataclass(frozen=True)
class Threshold:
    last_nonempty: int | None  #: largest multiple of the spacing with Q_R non-empty
    first_empty: int  #: the next multiple (Q_R empty from here on)
    iterations: int  #: of the margin's fixed point


def margin_start(s_v: np.ndarray, action_shape: tuple[int, ...]) -> np.ndarray:
    """K_0: the widest box that fits the action grid on S_V, -1 elsewhere (int32)."""
    return np.where(s_v, (min(action_shape) - 1) // 2, -1).astype(np.int32)


def erosion_depth(q_v: np.ndarray, n_state: int) -> np.ndarray:
    """w: per pair, the largest m whose box of m nodes per side lies in Q_V and inside the grid
    (-1 off Q_V), int32."""
    states = int(np.prod(q_v.shape[:n_state]))
    out = np.full(q_v.shape, -1, dtype=np.int32)
    if q_v.ndim - n_state == 1:  # one action axis: the shorter of the runs left and right
        _depth_rows(q_v.reshape(states, -1), out.reshape(states, -1))
        return out
    m, inside = 0, q_v
    while inside.any():  # erode(Q_V, m) shrinks with m (a box of m is m boxes of 1)
        out[inside] = m
        m += 1
        inside = erode(q_v, (m,) * (q_v.ndim - n_state), n_state)
    return out


@numba.njit(cache=True, nogil=True)
def _depth_rows(q_v: np.ndarray, out: np.ndarray) -> None:
    """One action axis: w = min(run of Q_V ending at a, run starting at a) - 1."""
    n_rows, n_a = q_v.shape
    for i in range(n_rows):
        run = 0
        for j in range(n_a):
            run = run + 1 if q_v[i, j] else 0
            out[i, j] = run
        run = 0
        for j in range(n_a - 1, -1, -1):
            run = run + 1 if q_v[i, j] else 0
            out[i, j] = min(out[i, j], run) - 1


# ---- one action axis: Q_V pairs of a group of rows, solved level by level ----------------


@dataclass(frozen=True)
class PairBlock:
    """The Q_V pairs of the states first .. first + rows - 1, row by row (static)."""

    first: int  #: flat index of the block's first state
    row_ptr: np.ndarray  #: (rows + 1,) the pairs of row i are row_ptr[i]:row_ptr[i + 1]
    action: np.ndarray  #: (P,) action node of each pair (increasing within a row)
    corners: np.ndarray  #: (P, 2^d) successor corners (flat state indices)
    depth: np.ndarray  #: (P,) w of one_step mode; empty in invariant mode
    pred_ptr: np.ndarray  #: (n_S + 1,) the pairs looking up state t: pred[pred_ptr[t]:...]
    pred: np.ndarray  #: (P 2^d,) pair indices
    pair_row: np.ndarray  #: (P,) row of each pair


@dataclass(frozen=True)
class PairPiece:
    """The Q_V pairs of one row block, row by row: what a :class:`PairBlock` is joined from
    (made where the block's corners are, so only Q_V's pairs move between workers)."""

    counts: np.ndarray  #: (rows,) pairs per state row
    action: np.ndarray  #: (P,) action node of each pair, int32
    corners: np.ndarray  #: (P, 2^d) successor corners
    depth: np.ndarray  #: (P,) w of one_step mode, int32


def pair_piece(corners: np.ndarray, q_v: np.ndarray) -> PairPiece:
    """The Q_V pairs of one row block (``corners``, ``q_v``: its arrays, one action axis)."""
    states = int(np.prod(q_v.shape[:-1]))
    q, c = q_v.reshape(states, -1), corners.reshape(states, q_v.shape[-1], -1)
    row, action = np.nonzero(q)
    return PairPiece(np.bincount(row, minlength=states), action.astype(np.int32),
                     c[row, action], erosion_depth(q, 1)[q].astype(np.int32))


def pair_block(rows: slice, pieces: Sequence[PairPiece], n_states: int) -> PairBlock:
    """The Q_V pairs of consecutive row blocks (their pieces) starting at state row
    ``rows.start``: the same for both modes (one_step's w is unused in invariant mode)."""
    counts = np.concatenate([p.counts for p in pieces])
    pairs = np.concatenate([p.corners for p in pieces], axis=0)
    states = len(counts)
    row_ptr = np.zeros(states + 1, dtype=np.int64)
    np.cumsum(counts, out=row_ptr[1:])
    pred_ptr, pred = _predecessors(pairs, n_states)
    return PairBlock(rows.start * states // (rows.stop - rows.start), row_ptr,
                     np.concatenate([p.action for p in pieces]), pairs,
                     np.concatenate([p.depth for p in pieces]), pred_ptr, pred,
                     np.repeat(np.arange(states, dtype=np.int32), counts))


@numba.njit(cache=True, nogil=True)
def _predecessors(corners: np.ndarray, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Counting sort of the pairs by the states they look up (the outside index dropped)."""
    ptr = np.zeros(n_states + 2, dtype=np.int64)
    n_p, n_c = corners.shape
    for p in range(n_p):
        for c in range(n_c):
            if corners[p, c] < n_states:
                ptr[corners[p, c] + 2] += 1
    for t in range(2, n_states + 2):
        ptr[t] += ptr[t - 1]
    pred = np.empty(ptr[n_states + 1], dtype=np.int32)
    for p in range(n_p):
        for c in range(n_c):
            t = corners[p, c]
            if t < n_states:
                pred[ptr[t + 1]] = p
                ptr[t + 1] += 1
    return ptr[:n_states + 1].copy(), pred


def pair_step(block: PairBlock, prev: np.ndarray | tuple[np.ndarray, np.ndarray],
              s: np.ndarray, n_state: int, invariant: bool) -> tuple[np.ndarray, np.ndarray]:
    """(the block's rows of the greatest K at or below ``s`` with the other blocks' states held
    at ``s``, the K it was computed from), level by level (:func:`_levels`). ``prev``: the
    block's rows of K_0, or the previous call's result: then only the levels from the lowest
    at which another block's state now leaves are redone (below it nothing changed)."""
    k_pad = np.append(s.ravel(), np.int32(-1))
    if isinstance(prev, tuple):
        rows, seen = prev
        changed = k_pad[k_pad != seen]
        if not len(changed):
            return prev
        start = int(changed.min()) + 1
    else:
        rows, start = prev, 0
    out = np.empty(rows.size, dtype=np.int32)
    _levels(block.row_ptr, block.action, block.corners, block.depth, invariant,
            block.pred_ptr, block.pred, block.pair_row, k_pad, block.first, start, out)
    k_pad[block.first:block.first + out.size] = out
    return out.reshape(rows.shape), k_pad


def _pair_rows(handle: tuple[np.ndarray, np.ndarray], n_state: int) -> np.ndarray:
    return handle[0]


@numba.njit(cache=True, nogil=True)
def _best(row_ptr, action, depth, invariant, good, i, lo, hi, lo2, hi2) -> int:
    """best of row i over its good pairs (invariant: the longest run of consecutive actions,
    half of it; one_step: the largest w). Its witness (the run, or the pair) goes to lo, hi;
    in invariant mode the runner-up run (the longest other one) to lo2, hi2."""
    p0, p1 = row_ptr[i], row_ptr[i + 1]
    if not invariant:
        best, a = -1, 0
        for p in range(p0, p1):
            if good[p] and depth[p] > best:
                best, a = depth[p], p
        lo[i], hi[i] = a, a if best >= 0 else a - 1
        return best
    a, b, a2, b2 = 0, -1, 0, -1  # the two longest runs (empty: b = a - 1)
    start = -1
    for p in range(p0, p1 + 1):
        inside = p < p1 and good[p] and (start < 0 or action[p] == action[p - 1] + 1)
        if inside and start < 0:
            start = p
        elif not inside and start >= 0:
            if p - start > b - a + 1:
                a2, b2, a, b = a, b, start, p - 1
            elif p - start > b2 - a2 + 1:
                a2, b2 = start, p - 1
            start = p if p < p1 and good[p] else -1
    lo[i], hi[i], lo2[i], hi2[i] = a, b, a2, b2
    return (b - a) // 2  # a run of b - a + 1 pairs; -1 if none


@numba.njit(cache=True, nogil=True)
def _split(i, p, lo, hi, lo2, hi2, known) -> int:
    """The witness run of row i loses pair p: the longest of its two pieces and the runner-up
    is the new witness (the runner-up then unknown if it was the runner-up); its best."""
    la, lb, ra, rb, ua, ub = lo[i], p - 1, p + 1, hi[i], lo2[i], hi2[i]
    left, right, up = lb - la + 1, rb - ra + 1, ub - ua + 1
    if up >= left and up >= right:
        lo[i], hi[i] = ua, ub
        known[i] = False
    elif left >= right:
        lo[i], hi[i] = la, lb
        if right > up:
            lo2[i], hi2[i] = ra, rb
    else:
        lo[i], hi[i] = ra, rb
        if left > up:
            lo2[i], hi2[i] = la, lb
    return (hi[i] - lo[i]) // 2


@numba.njit(cache=True, nogil=True)
def _levels(row_ptr, action, corners, depth, invariant, pred_ptr, pred, pair_row, k_pad,
            first, start, out) -> None:
    """Own K by levels m = start, start + 1, ...: S starts as the states with K >= start - 1
    (>= 0); at level m, the other blocks' states with K = m - 1 and the own rows whose best
    fell below m leave S, and every departure turns the pairs that look the state up bad,
    re-evaluating a row only when a bad pair falls inside its witness (each pair turns bad
    once). A row leaving at level m has K = m - 1: S at the end of level m is S_R(m) given the
    other blocks' K. Own rows already out at ``start`` keep their K from ``k_pad``."""
    n = len(k_pad) - 1
    rows = len(row_ptr) - 1
    alive = k_pad >= max(start - 1, 0)
    good = np.ones(len(action), dtype=np.bool_)
    for p in range(len(action)):
        for c in range(corners.shape[1]):
            if not alive[corners[p, c]]:
                good[p] = False
    lo = np.zeros(rows, dtype=np.int64)
    hi = np.full(rows, -1, dtype=np.int64)
    lo2 = np.zeros(rows, dtype=np.int64)
    hi2 = np.full(rows, -1, dtype=np.int64)
    known = np.ones(rows, dtype=np.bool_)  # the runner-up run is the longest other run
    best = np.full(rows, -1, dtype=np.int64)
    for i in range(rows):
        out[i] = k_pad[first + i]
        if alive[first + i]:
            best[i] = _best(row_ptr, action, depth, invariant, good, i, lo, hi, lo2, hi2)
    # the other blocks' states, by the level at which they leave (K + 1)
    top = 0
    for t in range(n):
        if (t < first or t >= first + rows) and k_pad[t] + 1 > top:
            top = k_pad[t] + 1
    count = np.zeros(top + 2, dtype=np.int64)
    for t in range(n):
        if (t < first or t >= first + rows) and alive[t]:
            count[k_pad[t] + 2] += 1
    for m in range(1, top + 2):
        count[m] += count[m - 1]
    leave = np.empty(count[top + 1], dtype=np.int64)
    fill = count.copy()
    for t in range(n):
        if (t < first or t >= first + rows) and alive[t]:
            leave[fill[k_pad[t] + 1]] = t
            fill[k_pad[t] + 1] += 1
    stack = np.empty(n, dtype=np.int64)
    left = rows - np.sum(~alive[first:first + rows])
    m = start
    while left > 0:
        size = 0
        if m <= top:
            for e in range(count[m], count[m + 1]):
                alive[leave[e]] = False
                stack[size] = leave[e]
                size += 1
        for i in range(rows):
            if alive[first + i] and best[i] < m:
                alive[first + i] = False
                out[i] = m - 1
                left -= 1
                stack[size] = first + i
                size += 1
        while size > 0:
            size -= 1
            t = stack[size]
            for e in range(pred_ptr[t], pred_ptr[t + 1]):
                p = pred[e]
                if not good[p]:
                    continue
                good[p] = False
                i = pair_row[p]
                if not alive[first + i]:
                    continue
                if invariant and lo2[i] <= p <= hi2[i]:
                    known[i] = False  # the runner-up run is broken: the longest other unknown
                if p < lo[i] or p > hi[i]:
                    continue  # outside the witness: best unchanged
                if invariant and known[i]:
                    best[i] = _split(i, p, lo, hi, lo2, hi2, known)
                else:
                    known[i] = True
                    best[i] = _best(row_ptr, action, depth, invariant, good, i, lo, hi, lo2,
                                    hi2)
                if best[i] < m:
                    alive[first + i] = False
                    out[i] = m - 1
                    left -= 1
                    stack[size] = first + i
                    size += 1
        m += 1


def pair_groups(rows: Sequence[slice], viable_actions: np.ndarray, points: int
                ) -> list[list[int]]:
    """Consecutive row blocks grouped up to ``points`` viable pairs each (at least one)."""
    pairs = [int(viable_actions[r].sum()) for r in rows]
    groups: list[list[int]] = [[]]
    held = 0
    for i, n in enumerate(pairs):
        if groups[-1] and held + n > points:
            groups.append([])
            held = 0
        groups[-1].append(i)
        held += n
    return groups


# ---- several action axes: sweeps over the grid blocks ------------------------------------


def grid_step(corners: np.ndarray, q_v: np.ndarray, depth: np.ndarray | None, k: np.ndarray,
              s: np.ndarray, n_state: int, mode: Mode) -> np.ndarray:
    """min(K, best(K)) on one grid block's rows ``k`` of the margin, against the whole margin
    ``s`` (``depth``: w of one_step mode, None in invariant mode)."""
    states = k.size
    n_action = corners.ndim - 1 - n_state
    flat = corners.reshape(states, -1, corners.shape[-1])
    k_pad = np.append(s.ravel(), np.int32(-1))  # the "outside" index: in no S_R
    out = k.ravel().copy()
    active = np.flatnonzero(out >= 0)
    v = np.where(q_v.reshape(states, -1)[active],
                 np.minimum(k_pad[flat[active]].min(axis=-1), out[active, None]), -1)
    if mode == "one_step":
        out[active] = np.minimum(v, depth.reshape(states, -1)[active]).max(axis=1, initial=-1)
        return out.reshape(k.shape)
    v = v.reshape(len(active), *corners.shape[n_state:-1])
    best = np.full(len(active), -1, dtype=np.int32)
    m = 0
    while len(active):  # a box of m with v >= m somewhere: true up to best, false above
        fits = erode(v >= m, (m,) * n_action, 1).reshape(len(active), -1).any(axis=1)
        if not fits.any():
            break
        best[fits] = m
        m += 1
    out[active] = best
    return out.reshape(k.shape)


def _rows(k: np.ndarray, n_state: int) -> np.ndarray:
    return k


@dataclass(frozen=True)
class PairBlocks:
    """The Q_V pairs of a map with one action axis in groups of row blocks: each group's
    rows (``spans``) and its :class:`PairBlock` (a handle of the executor); both modes'
    margins are computed from the same blocks."""

    spans: list[slice]
    blocks: list[Any]


def pair_blocks(ex: Executor, rows: Sequence[slice], corners: Sequence[Any],
                q_v: Sequence[Any], n_states: int, viable_actions: np.ndarray | None = None,
                points: int | None = None) -> PairBlocks:
    """The pair blocks of the grid blocks ``rows`` in groups of up to ``points`` viable pairs
    (``viable_actions``: per state; default: all in one group)."""
    groups = ([list(range(len(rows)))] if viable_actions is None or points is None
              else pair_groups(rows, viable_actions, points))
    spans = [slice(rows[g[0]].start, rows[g[-1]].stop) for g in groups]
    pieces = ex.map(pair_piece, corners, q_v)
    return PairBlocks(spans, ex.map(pair_block, spans, [[pieces[i] for i in g] for g in groups],
                                    n_states=n_states))


def margin_blocks(ex: Executor, rows: Sequence[slice], corners: Sequence[Any],
                  q_v: Sequence[Any], s_v: np.ndarray, action_shape: tuple[int, ...],
                  mode: Mode, viable_actions: np.ndarray | None = None,
                  points: int | None = None, pairs: PairBlocks | None = None
                  ) -> tuple[np.ndarray, int]:
    """(K*, iterations): the robustness margin of every state, from the grid blocks ``rows``
    (their corners and Q_V); with one action axis on groups of up to ``points`` viable pairs
    (``viable_actions``: per state; default: all in one group), or on ``pairs`` already built
    from them."""
    if mode not in MODES:
        raise ValueError(f"unknown robust mode {mode!r}")
    n_state = s_v.ndim
    k0 = margin_start(s_v, action_shape)
    if len(action_shape) > 1:
        depth = (ex.map(erosion_depth, q_v, n_state=n_state) if mode == "one_step"
                 else [None] * len(rows))
        _, margin, iterations = greatest_fixed_point(
            ex, grid_step, rows, [corners, q_v, depth], [k0[r] for r in rows], k0, n_state,
            {"n_state": n_state, "mode": mode}, own=_rows, bottom=-1)
        return margin, iterations
    if pairs is None:
        pairs = pair_blocks(ex, rows, corners, q_v, s_v.size, viable_actions, points)
    _, margin, iterations = greatest_fixed_point(
        ex, pair_step, pairs.spans, [pairs.blocks], [k0[r] for r in pairs.spans], k0, n_state,
        {"n_state": n_state, "invariant": mode == "invariant"}, own=_pair_rows, bottom=-1,
        settles=True)
    return margin, iterations


def threshold_from_margin(margin: np.ndarray, iterations: int) -> Threshold:
    """The noise threshold of a mode: the largest margin (None if S_V is empty)."""
    top = int(margin.max(initial=-1))
    return Threshold(None if top < 0 else top, top + 1, iterations)


def _level(corners: np.ndarray, q_v: np.ndarray, s: np.ndarray, widths: tuple[int, ...],
           n_state: int, mode: Mode) -> np.ndarray:
    """Q_R = F(S_R) on one block, for S_R known."""
    start = robust_start(q_v, q_v, widths, n_state, mode)
    return robust_step(corners, q_v, start, s, widths, n_state, mode)


def robust_from_margin(ex: Executor, corners: Sequence[Any], q_v: Sequence[Any],
                       margin: np.ndarray, widths: tuple[int, ...], mode: Mode
                       ) -> tuple[list[Any], np.ndarray]:
    """(Q_R blocks, S_R) of the box of m = ``widths`` nodes on every axis, in one pass:
    S_R = {K >= m}, Q_R = F_m(S_R). Raises if proj(Q_R) != S_R (the identity of the module
    doc: a mismatch is a bug, never a result)."""
    if len(set(widths)) != 1:
        raise ValueError(f"the margin covers boxes of equal half-widths, not {widths}")
    s = margin >= widths[0]
    n_state = margin.ndim
    q_r = ex.map(_level, corners, q_v, s=s, widths=tuple(widths), n_state=n_state, mode=mode)
    s_r = state_set(ex, q_r, n_state)
    if not np.array_equal(s_r, s):
        raise RuntimeError(f"robust set from the margin is not a fixed point ({mode}, {widths})")
    return q_r, s_r


def noise_threshold(q_n: np.ndarray, q_v: np.ndarray, corners: np.ndarray, n_state: int,
                    mode: Mode) -> Threshold:
    """The noise threshold of ``mode``, in memory (from :func:`margin_blocks`)."""
    margin, iterations = margin_blocks(LocalExecutor(), [slice(0, len(q_v))], [corners], [q_v],
                                       project(q_v, n_state), q_v.shape[n_state:], mode)
    return threshold_from_margin(margin, iterations)
