"""Conservative membership of continuous next states in a state set on the grid (docs/method.md,
'Conservative lookup').

s' lies in S_X iff every corner of the grid cell containing s' is in S_X (2^d corners in
d-D); a point on a grid node (within 1e-12 relative) needs that node only; a point outside
the grid's range is in no set. The corner indices do not depend on S_X, so they are computed
once per transition map (:func:`successor_corners`) and every membership test afterwards is
one gather (:func:`in_set`).
"""

from __future__ import annotations

import itertools

import numpy as np

NODE_TOLERANCE = 1e-12  #: relative tolerance for "exactly on a grid node"


def successor_corners(next_state: np.ndarray, state_values: list[np.ndarray]) -> np.ndarray:
    """Flat state-grid indices (..., 2^d) of the cell corners around each next state.

    ``next_state`` has shape (..., d) (NaN where there is no successor); ``state_values`` are
    the d state-axis coordinate vectors (uniform). Out-of-range or NaN successors get index
    ``n_S`` (one past the last state), which :func:`in_set` reads as "not in the set".
    """
    d = len(state_values)
    shape = tuple(len(v) for v in state_values)
    n_states = int(np.prod(shape))
    lead = next_state.shape[:-1]
    x = next_state.reshape(-1, d)
    lower = np.empty((x.shape[0], d), dtype=np.int64)
    upper = np.empty((x.shape[0], d), dtype=np.int64)
    outside = np.zeros(x.shape[0], dtype=bool)
    for k, v in enumerate(state_values):
        spacing = v[1] - v[0]
        u = (x[:, k] - v[0]) / spacing  # position in units of the spacing
        with np.errstate(invalid="ignore"):
            nearest = np.rint(u)
            node = v[0] + nearest * spacing
            # on a node: within 1e-12 of its value (of the spacing, for a node at 0)
            on_node = np.abs(x[:, k] - node) <= NODE_TOLERANCE * np.maximum(np.abs(node), spacing)
            lo = np.where(on_node, nearest, np.floor(u))
            hi = np.where(on_node, nearest, lo + 1)
            outside |= ~(lo >= 0) | ~(hi <= len(v) - 1)  # also catches NaN
        lower[:, k] = np.where(outside, 0, lo)
        upper[:, k] = np.where(outside, 0, hi)
    corners = np.empty((x.shape[0], 2**d), dtype=np.int64)
    for c, pick in enumerate(itertools.product((0, 1), repeat=d)):
        idx = np.where(np.array(pick, dtype=bool), upper, lower)
        corners[:, c] = np.ravel_multi_index(tuple(idx.T), shape)
    corners[outside] = n_states
    return corners.reshape(*lead, 2**d)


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
