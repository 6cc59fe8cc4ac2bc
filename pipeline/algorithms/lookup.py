"""Conservative membership of continuous next states in a state set on the grid (docs/method.md,
'Conservative lookup').

s' lies in S_X iff every corner of the grid cell containing s' is in S_X (2^d corners in
d-D); a point on a grid node (within 1e-12 relative) needs that node only; a point outside
the grid's range is in no set. The corner indices do not depend on S_X, so they are computed
once per transition map (:func:`successor_corners`) and every membership test afterwards is
one gather (:func:`in_set`).

The nearest-node rule (``rule="nearest"``, other tools' choice, offered to compare numbers
with them): s' lies in S_X iff the node nearest to it does, one "corner" per successor. It is
not a sound inner approximation: it admits successors whose cell leaves S_X.
"""

from __future__ import annotations

import numba
import numpy as np

NODE_TOLERANCE = 1e-12  #: relative tolerance for "exactly on a grid node"


RULES = ("conservative", "nearest")


def successor_corners(next_state: np.ndarray, state_values: list[np.ndarray],
                      rule: str = "conservative") -> np.ndarray:
    """Flat state-grid indices (..., 2^d) of the cell corners around each next state, or
    (..., 1) of its nearest node under ``rule="nearest"``.

    ``next_state`` has shape (..., d) (NaN where there is no successor); ``state_values`` are
    the d state-axis coordinate vectors (uniform). Out-of-range or NaN successors get index
    ``n_S`` (one past the last state), which :func:`in_set` reads as "not in the set".
    """
    d = len(state_values)
    lead = next_state.shape[:-1]
    x = np.ascontiguousarray(next_state, dtype=np.float64).reshape(-1, d)
    first = np.array([v[0] for v in state_values], dtype=np.float64)
    spacing = np.array([v[1] - v[0] for v in state_values], dtype=np.float64)
    dims = np.array([len(v) for v in state_values], dtype=np.int64)
    if rule == "nearest":
        return _nearest(x, first, spacing, dims).reshape(*lead, 1)
    if rule != "conservative":
        raise ValueError(f"lookup rule: one of {RULES} (got {rule!r})")
    corners = np.empty((x.shape[0], 2**d), dtype=np.int64)
    _corners(x, first, spacing, dims, NODE_TOLERANCE, corners)
    return corners.reshape(*lead, 2**d)


@numba.njit(cache=True, nogil=True)
def _corners(x: np.ndarray, first: np.ndarray, spacing: np.ndarray, dims: np.ndarray,
             tol: float, out: np.ndarray) -> None:
    """Per point: the corners of its cell, C order over the state axes (the last fastest);
    a point within ``tol`` (relative) of a node needs that node only on that axis."""
    n, d = x.shape
    n_states = 1
    for k in range(d):
        n_states *= dims[k]
    lower = np.empty(d, dtype=np.int64)
    upper = np.empty(d, dtype=np.int64)
    for i in range(n):
        outside = False
        for k in range(d):
            u = (x[i, k] - first[k]) / spacing[k]  # position in units of the spacing
            if not np.isfinite(u):
                outside = True
                break
            nearest = np.rint(u)
            node = first[k] + nearest * spacing[k]
            # on a node: within tol of its value (of the spacing, for a node at 0)
            if abs(x[i, k] - node) <= tol * max(abs(node), spacing[k]):
                lo, hi = nearest, nearest
            else:
                lo = np.floor(u)
                hi = lo + 1
            if not (lo >= 0) or not (hi <= dims[k] - 1):
                outside = True
                break
            lower[k], upper[k] = int(lo), int(hi)
        for c in range(2**d):
            if outside:
                out[i, c] = n_states
                continue
            flat = 0
            for k in range(d):
                bit = (c >> (d - 1 - k)) & 1  # itertools.product order: the last axis fastest
                flat = flat * dims[k] + (upper[k] if bit else lower[k])
            out[i, c] = flat


def _nearest(x: np.ndarray, first: np.ndarray, spacing: np.ndarray, dims: np.ndarray
             ) -> np.ndarray:
    """Flat index of the nearest node per point; ``n_S`` outside the grid's range (as the
    conservative rule: beyond the end nodes by more than its node tolerance) or NaN."""
    with np.errstate(invalid="ignore"):
        u = (x - first) / spacing
        node = first + np.rint(u) * spacing
        slack = NODE_TOLERANCE * np.maximum(np.abs(node), spacing) / spacing
        inside = np.all(np.isfinite(u) & (u >= -slack) & (u <= dims - 1 + slack), axis=1)
    index = np.clip(np.rint(np.where(np.isfinite(u), u, 0.0)), 0, dims - 1).astype(np.int64)
    flat = np.ravel_multi_index(tuple(index.T), tuple(int(n) for n in dims))
    return np.where(inside, flat, int(np.prod(dims)))


def in_set(corners: np.ndarray, state_set: np.ndarray) -> np.ndarray:
    """Conservative membership: True where every corner is in ``state_set`` (bool, state grid)."""
    padded = np.append(state_set.ravel(), False)
    out = padded[corners[..., 0]]
    for c in range(1, corners.shape[-1]):  # 2^d gathers beat one gather and a reduction
        out &= padded[corners[..., c]]
    return out


def in_set_where(corners: np.ndarray, state_set: np.ndarray, where: np.ndarray) -> np.ndarray:
    """``where & in_set(corners, state_set)``, gathering at the pairs of ``where`` only."""
    out = np.zeros(where.shape, dtype=bool)
    pick = np.flatnonzero(where)
    out.ravel()[pick] = in_set(corners.reshape(-1, corners.shape[-1])[pick], state_set)
    return out
