"""Bifurcation diagram of a 1-D apex map over its action (paper §II-B, Fig. bifurcation).

Fixed points (period 1). For each action column alpha, d(s) = P(s, alpha) - s on the grid
brackets the fixed points s* (P(s*, alpha) = s*): a sign change of d between consecutive
grid states that are both ok, or a node where |d| <= tol. In a cell with one failing corner
the grid sees no sign change, but a root may lie between the ok corner and the model's
failure boundary: bisection on the model looks for one (:func:`_edge_brackets`). Each
bracket is refined by Brent's method on the model itself (not the grid), so
|P(s*) - s*| < 1e-9 however coarse the grid; a bracket in which the model fails, or whose
root is a jump of P rather than a zero of d, is dropped. The slope P'(s*) is a
Richardson-extrapolated central difference on the model,
    D(h) = (P(s* + h) - P(s* - h)) / (2 h),   P' = (4 D(h) - D(2 h)) / 3 + O(h^4),
(a plain central or a one-sided second-order difference where a stencil point fails; NaN if
both sides fail), with h = 1e-5 shrunk tenfold while the estimate still changes (next to a
failure boundary); s* is stable iff |P'(s*)| < 1.

Folds. Where a stable and an unstable branch end in the same column, they meet at a fold
(saddle-node: P = s and P' = 1) before the next column. :func:`complete_folds` locates it on
the model, adds the two roots of any further column where they lie in one grid cell (the
grid sees no sign change there), and samples the branches between the grid's last column and
the fold (FixedPoints.fold_arc) so that the figures draw them meeting.

The basins of the stable fixed points are :mod:`.basins`'s, the branches the figures draw
:mod:`.branches`'s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from models.base import OK

Step = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]

#: the algorithm's version: part of the keys of the cached figures drawn from its results
#: (their stores do not depend on it); bump when fixed points, folds or basins change
VERSION = "2"
#: a refined root must satisfy |P(s*) - s*| below this (docs/interpretations.md, 'Fixed points
#: of the bifurcation diagram')
MAX_RESIDUAL = 1e-9
SLOPE_STEP = 1e-5  #: h of the slope's difference quotients (in s)
SLOPE_AGREEMENT = 1e-6  #: relative change of the slope at h / 10 below which h is kept
FOLD_ARC = 8  #: fixed points drawn on each side of a fold, between it and the grid's last column


def _empty(dtype=float, shape=(0,)) -> np.ndarray:
    return np.empty(shape, dtype=dtype)


@dataclass(frozen=True)
class FixedPoints:
    """Period-1 fixed points, one entry per (alpha column, root), sorted by column then s;
    and the folds (saddle-nodes) located between columns by :func:`complete_folds`."""

    column: np.ndarray  #: index of the alpha column, int
    alpha: np.ndarray  #: angle of attack [rad]
    s: np.ndarray  #: the fixed point s*
    slope: np.ndarray  #: dP/ds at s* (NaN if the model fails on both sides)
    stable: np.ndarray  #: |slope| < 1, bool
    residual: np.ndarray  #: |P(s*) - s*| evaluated on the model
    fold_alpha: np.ndarray = field(default_factory=_empty)  #: alpha of each fold [rad]
    fold_s: np.ndarray = field(default_factory=_empty)  #: s of each fold
    #: per fold, the two fixed points (indices) of the last column before it, lower s first
    fold_ends: np.ndarray = field(default_factory=lambda: _empty(np.int64, (0, 2)))
    #: per fold, fixed points (alpha [rad], s) on the model along the curve from the lower end
    #: through the fold (the middle one) to the upper end: (n_folds, 2 FOLD_ARC + 1, 2)
    fold_arc: np.ndarray = field(default_factory=lambda: _empty(float, (0, 2 * FOLD_ARC + 1, 2)))

    def __len__(self) -> int:
        return len(self.s)


class _ModelFailed(Exception):
    """The model did not reach a next apex inside a bracket."""


def _evaluate(step: Step, s: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """P(s, alpha) on the model, NaN where the outcome is not ok."""
    pts = np.stack(np.broadcast_arrays(np.asarray(s, float), np.asarray(alpha, float)), axis=1)
    nxt, out = step(pts)
    return np.where(np.asarray(out) == OK, np.asarray(nxt, float)[:, 0], np.nan)


def _refine(step: Step, lo: float, hi: float, alpha: float, xtol: float) -> float | None:
    """Brent's root of P(s, alpha) - s in [lo, hi], or None if the model fails in there."""

    def d(s: float) -> float:
        p = _evaluate(step, np.array([s]), np.array([alpha]))[0]
        if not np.isfinite(p):
            raise _ModelFailed
        return p - s

    try:
        return float(brentq(d, lo, hi, xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=200))
    except (_ModelFailed, ValueError, RuntimeError):
        return None


def _stencil(step: Step, s: np.ndarray, alpha: np.ndarray, h: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """P'(s*) by the most accurate difference quotient with step h that the model allows
    (Richardson central, central, one-sided second order; NaN if none), and |P(s*) - s*|."""
    offsets = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) * h
    p = _evaluate(step, (s[:, None] + offsets).ravel(), np.repeat(alpha, 5)).reshape(-1, 5)
    m2, m1, p0, p1, p2 = p.T
    richardson = (8 * (p1 - m1) - (p2 - m2)) / (12 * h)  # = (4 D(h) - D(2h)) / 3
    central = (p1 - m1) / (2 * h)
    forward = (-3 * p0 + 4 * p1 - p2) / (2 * h)
    backward = (3 * p0 - 4 * m1 + m2) / (2 * h)
    slope = backward
    for better in (forward, central, richardson):  # the most accurate that is defined
        slope = np.where(np.isfinite(better), better, slope)
    return slope, np.abs(p0 - s)


def _slopes(step: Step, s: np.ndarray, alpha: np.ndarray, h: float, shrink: int = 3
            ) -> tuple[np.ndarray, np.ndarray]:
    """P'(s*) and |P(s*) - s*|: :func:`_stencil` with h, then h / 10, ... (up to ``shrink``
    times) while two successive estimates differ by more than SLOPE_AGREEMENT (relative):
    next to a failure boundary P can curve so much that h is too coarse (or the stencil
    does not fit)."""
    slope, residual = _stencil(step, s, alpha, h)
    todo = np.arange(len(s))
    for k in range(1, shrink + 1):
        if not len(todo):
            break
        finer, _ = _stencil(step, s[todo], alpha[todo], h / 10**k)
        with np.errstate(invalid="ignore"):
            agree = np.abs(finer - slope[todo]) <= SLOPE_AGREEMENT * np.maximum(1, np.abs(finer))
        moved = np.isfinite(finer) & ~agree
        slope[todo[moved]] = finer[moved]
        todo = todo[moved]
    return slope, residual


def _edge_brackets(step: Step, s_values: np.ndarray, alpha_values: np.ndarray, ok: np.ndarray,
                   d: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brackets (lo, hi, column) of the fixed points in cells with one failing corner.

    There the grid sees no sign change of d = P(s) - s, but a root may lie between the ok
    corner and the model's failure boundary inside the cell. Bisection on the model (all
    such cells at once) keeps an ok end with the ok corner's sign of d and a failing end,
    until a midpoint has the other sign (a bracket) or the ends are within tol (none).
    """
    i, j = np.nonzero(ok[:-1] ^ ok[1:])  # cell [s_i, s_{i+1}] of column j
    lower_ok = ok[i, j]
    good = np.where(lower_ok, s_values[i], s_values[i + 1])
    bad = np.where(lower_ok, s_values[i + 1], s_values[i])
    d_good = np.where(lower_ok, d[i, j], d[i + 1, j])
    active = np.abs(d_good) > tol  # a root on the ok node is found as a node root
    found = np.zeros(len(i), dtype=bool)
    other = np.full(len(i), np.nan)  # the midpoint with the other sign
    while active.any():
        k = np.flatnonzero(active)
        mid = (good[k] + bad[k]) / 2
        with np.errstate(invalid="ignore"):
            d_mid = _evaluate(step, mid, alpha_values[j[k]]) - mid
            flipped = np.sign(d_mid) * np.sign(d_good[k]) < 0
            same = np.sign(d_mid) == np.sign(d_good[k])
        found[k[flipped]] = True
        other[k[flipped]] = mid[flipped]
        good[k[same]] = mid[same]
        failed = ~flipped & ~same  # the model fails (or d is 0: refined like a bracket)
        zero = failed & np.isfinite(d_mid)
        found[k[zero]], other[k[zero]] = True, mid[zero]
        bad[k[failed & ~zero]] = mid[failed & ~zero]
        active[k] = ~flipped & ~zero & (np.abs(good[k] - bad[k]) > tol)
    lo = np.minimum(good, other)[found]
    hi = np.maximum(good, other)[found]
    return lo, hi, j[found]


def fixed_points(step: Step, s_values: np.ndarray, alpha_values: np.ndarray,
                 outcome: np.ndarray, next_state: np.ndarray, tol: float = 1e-12,
                 folds: bool = True) -> FixedPoints:
    """Period-1 fixed points of every alpha column, bracketed on the grid, refined on ``step``.

    ``step(points (N, 2) = (s, alpha [rad])) -> (next_state (N, 1), outcome (N,))``; the map
    arrays are (n_s, n_alpha) and (n_s, n_alpha, 1) on ``s_values`` x ``alpha_values`` [rad].
    A node with |P(s) - s| <= tol is a fixed point itself; brackets are refined to tol / 10.
    With ``folds``, :func:`complete_folds` then locates the folds between these columns (a
    caller that splits the map into blocks of columns calls it on the concatenation instead).
    """
    s_values = np.asarray(s_values, float)
    alpha_values = np.asarray(alpha_values, float)
    ok = outcome == OK
    d = np.where(ok, next_state[..., 0] - s_values[:, None], np.nan)
    sign = np.where(ok, np.where(np.abs(d) <= tol, 0, np.sign(d)), np.nan)
    with np.errstate(invalid="ignore"):
        bracket = sign[:-1] * sign[1:] < 0  # (n_s - 1, n_alpha): both ok, strict sign change
    on_node = sign == 0
    cols, roots = [], []
    i_node, j_node = np.nonzero(on_node)
    cols.append(j_node)
    roots.append(s_values[i_node])
    i_br, j_br = np.nonzero(bracket)
    lo_br, hi_br = s_values[i_br], s_values[i_br + 1]
    lo_edge, hi_edge, j_edge = _edge_brackets(step, s_values, alpha_values, ok, d, tol)
    j_br = np.r_[j_br, j_edge].astype(np.int64)
    refined = [_refine(step, lo, hi, alpha_values[j], tol / 10)
               for lo, hi, j in zip(np.r_[lo_br, lo_edge], np.r_[hi_br, hi_edge], j_br,
                                    strict=True)]
    keep = np.array([r is not None for r in refined], dtype=bool)
    cols.append(j_br[keep])
    roots.append(np.array([r for r in refined if r is not None], dtype=float))
    column = np.concatenate(cols).astype(np.int64)
    s_star = np.concatenate(roots)
    order = np.lexsort((s_star, column))
    column, s_star = column[order], s_star[order]
    alpha = alpha_values[column]
    if len(s_star):
        slope, residual = _slopes(step, s_star, alpha, SLOPE_STEP)
    else:
        slope = residual = np.empty(0)
    real = residual < MAX_RESIDUAL  # drops jumps of P that brentq took for roots (and NaN)
    slope, residual = slope[real], residual[real]
    column, alpha, s_star = column[real], alpha[real], s_star[real]
    with np.errstate(invalid="ignore"):
        stable = np.abs(slope) < 1
    fp = FixedPoints(column=column, alpha=alpha, s=s_star, slope=slope, stable=stable,
                     residual=residual)
    return complete_folds(step, fp, alpha_values, tol) if folds else fp


#: columns past the last one the grid resolves in which a fold's two roots are still looked for
MAX_FOLD_COLUMNS = 8
FOLD_SLOPE_TOLERANCE = 1e-3  #: |P'(s_f) - 1| a located fold must satisfy


def _fold(step: Step, alpha_values: np.ndarray, j: int, direction: int, s1: float, s2: float,
          sigma: float, tol: float, on_grid: Callable[[int], bool]
          ) -> tuple[list[tuple[int, float, float]], float, float, np.ndarray] | None:
    """The fold that ends the pair of roots s1 < s2 of column j towards column j + direction.

    e(s, alpha) = sigma (P(s, alpha) - s) is positive between the pair. Walking columns c in
    the direction, the pair is still there iff max e(., alpha_c) over [s1, s2] > 0 (then it
    lies inside one grid cell, where the grid sees no sign change: both roots are refined by
    Brent on either side of the maximum). At the first column without it, the fixed points
    between alpha_j and alpha_c form the curve alpha = A(s) over [s1, s2] (A(s1) = A(s2) =
    alpha_j; A(s) the root of e(s, .) between alpha_j and alpha_c, by Brent), and the fold is
    its extremum: there P(s, alpha) = s and dP/ds = 1. Returns (the recovered pairs as
    (column, lower root, upper root), alpha_f, s_f, the arc of A from the last pair through
    the fold (FixedPoints.fold_arc)), or None if the model fails, the neighbourhood is not a
    simple fold, or the walk reaches a column where the grid has found roots near the pair
    (``on_grid(c)``: the branches go on there, a bracket was only lost on the way).
    """
    def e(s: float, alpha: float) -> float:
        p = _evaluate(step, np.array([s]), np.array([alpha]))[0]
        if not np.isfinite(p):
            raise _ModelFailed
        return float(sigma * (p - s))

    pairs: list[tuple[int, float, float]] = []
    options = {"xatol": tol, "maxiter": 500}
    try:
        c = j + direction
        while True:
            if not 0 <= c < len(alpha_values) or len(pairs) > MAX_FOLD_COLUMNS or on_grid(c):
                return None
            a = alpha_values[c]
            if e(s1, a) >= 0 or e(s2, a) >= 0:
                return None  # the roots do not close in between s1 and s2: not a simple fold
            peak = minimize_scalar(lambda s, a=a: -e(s, a), bounds=(s1, s2), method="bounded",
                                   options=options)
            if -peak.fun <= 0:
                break
            lo = brentq(e, s1, peak.x, args=(a,), xtol=tol / 10, maxiter=200)
            hi = brentq(e, peak.x, s2, args=(a,), xtol=tol / 10, maxiter=200)
            pairs.append((c, lo, hi))
            c += direction
        a_lo, a_hi = sorted((alpha_values[j], alpha_values[c]))

        def curve(s: float) -> float:  # A(s)
            return brentq(lambda a: e(s, a), a_lo, a_hi, xtol=1e-15, maxiter=200)

        best = minimize_scalar(lambda s: -direction * curve(s), bounds=(s1, s2),
                               method="bounded", options=options)
        s_f = float(best.x)
        a_f = curve(s_f)
        lo, hi = (pairs[-1][1], pairs[-1][2]) if pairs else (s1, s2)
        a_end = alpha_values[pairs[-1][0] if pairs else j]
        arc_s = np.r_[np.linspace(lo, s_f, FOLD_ARC + 1), np.linspace(s_f, hi, FOLD_ARC + 1)[1:]]
        arc_a = np.array([a_end] + [curve(s) for s in arc_s[1:FOLD_ARC]] + [a_f]
                         + [curve(s) for s in arc_s[FOLD_ARC + 1:-1]] + [a_end])
    except (_ModelFailed, ValueError, RuntimeError):
        return None
    slope, residual = _slopes(step, np.array([s_f]), np.array([a_f]), SLOPE_STEP)
    if not (s1 < s_f < s2 and a_lo < a_f < a_hi and residual[0] < MAX_RESIDUAL
            and abs(slope[0] - 1) < FOLD_SLOPE_TOLERANCE):
        return None
    return pairs, a_f, s_f, np.stack([arc_a, arc_s], axis=1)


def complete_folds(step: Step, fp: FixedPoints, alpha_values: np.ndarray, tol: float = 1e-12
                   ) -> FixedPoints:
    """``fp`` with its folds located on the model (and the roots next to a fold that lie within
    one grid cell added): docs/interpretations.md, 'Folds of the bifurcation diagram'.

    A fold is looked for at every pair of neighbouring roots of a column (one with slope below
    1, one above) that has no root nearby in the next (or previous) column (:func:`_fold`).
    ``alpha_values`` [rad] are all columns of ``fp``.
    """
    alpha_values = np.asarray(alpha_values, float)
    add_col: list[int] = []
    add_s: list[float] = []
    found = []  # (alpha_f, s_f, arc, end column, lower s, upper s)
    for j in np.unique(fp.column):
        here = np.flatnonzero(fp.column == j)
        for i, k in zip(here[:-1], here[1:], strict=True):
            g_i, g_k = fp.slope[i] - 1, fp.slope[k] - 1  # d(P - s)/ds at the two roots
            if not (np.isfinite(g_i) and np.isfinite(g_k) and g_i * g_k < 0):
                continue
            s1, s2 = float(fp.s[i]), float(fp.s[k])

            def on_grid(c: int, s1: float = s1, s2: float = s2) -> bool:  # roots near the pair
                return bool(((fp.column == c) & (fp.s >= 2 * s1 - s2)
                             & (fp.s <= 2 * s2 - s1)).any())

            for direction in (1, -1):
                c = j + direction
                if not 0 <= c < len(alpha_values) or on_grid(c):
                    continue  # the branches go on (or leave the grid)
                fold = _fold(step, alpha_values, int(j), direction, s1, s2, np.sign(g_i), tol,
                             on_grid)
                if fold is None:
                    continue
                pairs, a_f, s_f, arc = fold
                for c_p, lo, hi in pairs:
                    add_col += [c_p, c_p]
                    add_s += [lo, hi]
                end = pairs[-1] if pairs else (int(j), s1, s2)
                found.append((a_f, s_f, arc, *end))
    column, s_star = fp.column, fp.s
    slope, residual = fp.slope, fp.residual
    if add_col:
        new_col, new_s = np.array(add_col, dtype=np.int64), np.array(add_s)
        new_slope, new_res = _slopes(step, new_s, alpha_values[new_col], SLOPE_STEP)
        real = new_res < MAX_RESIDUAL
        column = np.r_[column, new_col[real]]
        s_star = np.r_[s_star, new_s[real]]
        slope, residual = np.r_[slope, new_slope[real]], np.r_[residual, new_res[real]]
    order = np.lexsort((s_star, column))
    column, s_star, slope, residual = column[order], s_star[order], slope[order], residual[order]
    ends, fold_alpha, fold_s, arcs = [], [], [], []
    for a_f, s_f, arc, c, lo, hi in found:
        idx = [np.flatnonzero((column == c) & (s_star == v)) for v in (lo, hi)]
        if all(len(i) == 1 for i in idx):
            ends.append([int(idx[0][0]), int(idx[1][0])])
            fold_alpha.append(a_f)
            fold_s.append(s_f)
            arcs.append(arc)
    with np.errstate(invalid="ignore"):
        stable = np.abs(slope) < 1
    return FixedPoints(column=column, alpha=alpha_values[column], s=s_star, slope=slope,
                       stable=stable, residual=residual, fold_alpha=np.array(fold_alpha, float),
                       fold_s=np.array(fold_s, float),
                       fold_ends=np.array(ends, dtype=np.int64).reshape(-1, 2),
                       fold_arc=np.array(arcs, float).reshape(-1, 2 * FOLD_ARC + 1, 2))
