"""Basins of attraction of the passive map's stable fixed points (paper §II-B, Fig. 2).

At a fixed alpha, a state s_0 is in the basin of the stable fixed point s* if its
iterates s_{k+1} = P(s_k) converge to s*. The map is the cached column interpolated
linearly in s: a point in the cell [s_i, s_{i+1}] maps to the weighted mean of P(s_i) and
P(s_{i+1}) if both corners are ok (a point on a node, within 1e-12, needs that node only);
in a cell with a failing corner it is stepped on the model (the model is defined up to its
failure boundary inside the cell; without a model it fails); when it leaves [s_lo, s_hi]
it fails. All grid states of all columns are iterated together until each has entered the
certified trapping interval of an attracting fixed point of this map (:func:`_attractors`;
that fixed point is O(spacing^2) from the exact s*), failed, or used up n_iter. Basins are
therefore on the grid's resolution, while the fixed points themselves are exact.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from models.base import OK
from pipeline.algorithms.lookup import NODE_TOLERANCE
from pipeline.stages.bifurcation.algorithm import FixedPoints, Step, _evaluate


def _column_map(s_values: np.ndarray, nxt: np.ndarray, step: Step | None,
                alpha_values: np.ndarray | None) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """x -> P(x) of each point's column: the cached column interpolated linearly in s; in a cell
    with a failing corner, the model itself (with ``step``; else a failure). NaN: fails."""
    n_s, n_alpha = nxt.shape
    s0, spacing = s_values[0], s_values[1] - s_values[0]
    flat = nxt.ravel()  # i * n_alpha + j

    def advance(x: np.ndarray, col: np.ndarray) -> np.ndarray:
        u = (x - s0) / spacing
        lo = np.clip(np.floor(u), 0, n_s - 2).astype(np.int64)
        t = u - lo
        snap = NODE_TOLERANCE * np.maximum(np.abs(x), spacing) / spacing
        t = np.where(np.abs(t) <= snap, 0.0, np.where(np.abs(t - 1) <= snap, 1.0, t))
        inside = (t >= 0) & (t <= 1)
        a, b = flat[lo * n_alpha + col], flat[(lo + 1) * n_alpha + col]
        a = np.where(t == 1.0, 0.0, a)  # on a node: the other corner does not matter
        b = np.where(t == 0.0, 0.0, b)
        with np.errstate(invalid="ignore"):
            x_next = np.where(inside, (1 - t) * a + t * b, np.nan)
        if step is not None:  # inside a cell with a failing corner: the model itself
            exact = inside & (t > 0) & (t < 1) & ~np.isfinite(x_next)
            if exact.any():
                x_next[exact] = _evaluate(step, x[exact], alpha_values[col[exact]])
        return x_next

    return advance


def _attractors(s_values: np.ndarray, ok: np.ndarray, nxt: np.ndarray, columns: np.ndarray,
                s_star: np.ndarray, slope_star: np.ndarray,
                advance: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The attracting fixed point of the basins' map next to each stable s* and the radius of
    an interval around it that every orbit entering it converges in (NaN where there is none).

    On a cell [s_i, s_{i+1}] whose corners are both ok the map is linear with the secant
    slope m_i = (P(s_{i+1}) - P(s_i)) / spacing. Its fixed point near s* lies in the cell of s*
    or a neighbour (O(spacing^2) from s*); it attracts if |m_i| < 1. On the maximal run of such
    contracting cells around it the map is Lipschitz with a constant below one, so the
    interval around the fixed point that the run contains maps into itself: entering it is
    convergence, certified. Where s* lies in a cell with a failing corner, the map there is
    the model (``advance``, :func:`_column_map`) and its fixed point s* itself: the radius is
    the largest of spacing / 2^k on which 32 samples contract towards s* by (1 + |P'(s*)|) / 2.
    """
    n_s = len(s_values)
    s0, spacing = s_values[0], s_values[1] - s_values[0]
    with np.errstate(invalid="ignore"):
        slope = (nxt[1:] - nxt[:-1]) / spacing  # (n_s - 1, n_alpha) secant slopes
        contracting = ok[1:] & ok[:-1] & (np.abs(slope) < 1)
    fixed = np.full(len(s_star), np.nan)
    radius = np.full(len(s_star), np.nan)
    offsets = np.r_[-1.0, 1.0][:, None] * np.arange(1, 17) / 16
    for k, (j, s) in enumerate(zip(columns, s_star, strict=True)):
        i0 = int(np.clip(np.floor((s - s0) / spacing), 0, n_s - 2))
        best = None
        for i in (i0, i0 - 1, i0 + 1):
            if not 0 <= i <= n_s - 2 or not contracting[i, j]:
                continue
            m = slope[i, j]
            x = (nxt[i, j] - m * s_values[i]) / (1 - m)  # the linear piece's fixed point
            if s_values[i] - 1e-12 <= x <= s_values[i + 1] + 1e-12:
                if best is None or abs(x - s) < abs(best[1] - s):
                    best = (i, x)
        if best is not None:
            i, x = best
            lo = i
            while lo > 0 and contracting[lo - 1, j]:
                lo -= 1
            hi = i + 1
            while hi < n_s - 1 and contracting[hi, j]:
                hi += 1
            fixed[k] = x
            radius[k] = max(0.0, min(x - s_values[lo], s_values[hi] - x))
        elif advance is not None and not (ok[i0, j] and ok[i0 + 1, j]):
            rate = (1 + abs(slope_star[k])) / 2
            r = spacing
            for _ in range(40):
                xs = (s + r * offsets).ravel()
                with np.errstate(invalid="ignore"):
                    ys = advance(xs, np.full(len(xs), j))
                    if np.all(np.abs(ys - s) <= rate * np.abs(xs - s)):
                        fixed[k], radius[k] = s, r
                        break
                r /= 2
    return fixed, radius


def basins(s_values: np.ndarray, outcome: np.ndarray, next_state: np.ndarray,
           fp: FixedPoints, n_iter: int = 2000, step: Step | None = None,
           alpha_values: np.ndarray | None = None, first_column: int = 0,
           every: tuple[int, int] = (1, 1)) -> np.ndarray:
    """Index into ``fp`` of the stable fixed point each grid state converges to, or -1.

    Iterates the linearly interpolated cached map of each alpha column (all states at once)
    until a state enters the trapping interval of an attracting fixed point of that map
    (:func:`_attractors`), fails, or has used ``n_iter`` steps. With ``step`` (and the columns'
    ``alpha_values`` [rad]), a point in a cell with a failing corner is stepped on the model
    instead of failing: the model is defined up to its failure boundary inside the cell.
    The map arrays may be a block of columns: ``first_column`` is its first column in ``fp``.
    ``every`` = (k_s, k_a): only the states of every k_s-th row in every k_a-th column of the
    block start an orbit (a figure's grid: each orbit runs on the whole map, so those states
    get the basins they have on the full grid); the others are -1.
    """
    s_values = np.asarray(s_values, float)
    n_s, n_alpha = outcome.shape
    ok2 = outcome == OK
    nxt2 = np.where(ok2, next_state[..., 0], np.nan)
    alpha_values = None if alpha_values is None else np.asarray(alpha_values, float)
    advance = _column_map(s_values, nxt2, step, alpha_values)
    result = np.full(n_s * n_alpha, -1, dtype=np.int64)  # flat i * n_alpha + j
    # the stable fixed points of these columns, their attractors in the basins' map
    stable = np.flatnonzero(fp.stable & (fp.column >= first_column)
                            & (fp.column < first_column + n_alpha))
    cols = fp.column[stable] - first_column
    fixed, radius = _attractors(s_values, ok2, nxt2, cols, fp.s[stable], fp.slope[stable],
                                advance if step is not None else None)
    found = np.isfinite(fixed)
    stable, cols, fixed, radius = stable[found], cols[found], fixed[found], radius[found]
    if not len(stable):
        return result.reshape(n_s, n_alpha)
    # per column, padded with NaN: (n_alpha, k_max)
    rank = np.zeros(len(stable), dtype=np.int64)
    order = np.argsort(cols, kind="stable")
    starts = np.searchsorted(cols[order], cols[order])
    rank[order] = np.arange(len(stable)) - starts
    table_s = np.full((n_alpha, int(rank.max()) + 1), np.nan)
    table_r = np.full(table_s.shape, np.nan)
    table_i = np.full(table_s.shape, -1, dtype=np.int64)
    table_s[cols, rank] = fixed
    table_r[cols, rank] = radius
    table_i[cols, rank] = stable
    has_stable = np.isfinite(table_s).any(axis=1)

    # active states: flat start index, current s, column; only columns with an attractor
    drawn = np.zeros((n_s, n_alpha), dtype=bool)
    drawn[::every[0], ::every[1]] = True
    start = np.flatnonzero(ok2.ravel() & np.tile(has_stable, n_s) & drawn.ravel())
    x = s_values[start // n_alpha]
    col = start % n_alpha
    for _ in range(n_iter + 1):
        with np.errstate(invalid="ignore"):
            inside_trap = np.abs(x[:, None] - table_s[col]) <= table_r[col]
        done = inside_trap.any(axis=1)
        result[start[done]] = table_i[col[done], np.argmax(inside_trap[done], axis=1)]
        start, x, col = start[~done], x[~done], col[~done]
        if not len(start):
            break
        x = advance(x, col)  # one step; NaN marks a failure
        alive = np.isfinite(x)
        start, x, col = start[alive], x[alive], col[alive]
    return result.reshape(n_s, n_alpha)
