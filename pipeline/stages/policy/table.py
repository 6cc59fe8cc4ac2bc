"""A robust policy as a lookup table, evaluated with numpy only: this file imports nothing
else, so it can be copied beside ``robust_policy.npz`` and used in any controller.

The table holds, per grid node s and action node a, the guarantee g(s, a): the largest m such
that under action noise of up to m action nodes per side, every noisy action is viable and its
successor lies in the invariant robust set S_R(m) (-1 off Q_V), and v(s, a), the smallest
robustness margin K of the successor's cell corners. At a state x between nodes the
conservative rule of the sets applies: with c the corners of x's cell,

    G(x, a) = min_c g(c, a),   a*(x) = argmax_a G(x, a)   (ties: the larger min_c v(c, a),
                                                            then the middle of the tied),

and the noise guaranteed at x is G(x, a*) nodes per side (-1: x is outside S_V, no action
is safe). States and actions are in SI units (radians for angles), axes as in the npz.

    >>> policy = RobustPolicy.load("robust_policy.npz")
    >>> action, noise = policy(np.array([[0.6]]))     # a* and the guaranteed half-width
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

NODE_TOLERANCE = 1e-12  #: relative: a state this close to a node is on it (as the sets' lookup)


@dataclass(frozen=True)
class RobustPolicy:
    """The tables on the grid and the rule that evaluates them between nodes."""

    state_values: tuple[np.ndarray, ...]  #: SI coordinates of each state axis (uniform)
    action_values: tuple[np.ndarray, ...]  #: SI coordinates of each action axis (uniform)
    guarantee: np.ndarray  #: g(s, a) in action nodes per side, -1 off Q_V (grid-shaped)
    successor_margin: np.ndarray  #: v(s, a): min over the successor's corners of K (grid)
    state_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()

    @property
    def action_spacing(self) -> np.ndarray:
        """One action node per axis, SI."""
        return np.array([v[1] - v[0] for v in self.action_values])

    def __call__(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, n_state) SI states -> the actions a* (N, n_action) SI and the guaranteed noise
        half-width per action axis (N, n_action) SI (NaN actions and -1 x spacing outside S_V)."""
        index, nodes = self.choose(states)
        grids = np.meshgrid(*self.action_values, indexing="ij")
        flat = [g.ravel() for g in grids]
        actions = np.stack([f[np.maximum(index, 0)] for f in flat], axis=-1)
        actions[nodes < 0] = np.nan
        return actions, nodes[:, None] * self.action_spacing[None, :]

    def choose(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per state: the flat index of a* in the action grid and G(x, a*) in nodes."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        n_states = int(np.prod([len(v) for v in self.state_values]))
        g = self.guarantee.reshape(n_states, -1)
        v = self.successor_margin.reshape(n_states, -1)
        corners = cell_corners(states, self.state_values)
        inside = (corners < n_states).all(axis=1)
        safe = np.where(inside[:, None], corners, 0)
        big_g = np.min(g[safe], axis=1)  # (N, n_actions): over the corners
        big_v = np.min(v[safe], axis=1)
        big_g[~inside] = -1
        return best_actions(big_g, big_v, tuple(len(a) for a in self.action_values))


def best_actions(g: np.ndarray, v: np.ndarray, action_shape: tuple[int, ...] | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per row: argmax of g, ties broken by the larger v, then by the tied action nearest the
    tied actions' centroid (the middle of a run of equally good actions); and that g.
    ``action_shape``: the action grid's shape (default: one axis)."""
    score = g.astype(np.int64) * (int(v.max(initial=0)) + 2) + (v.astype(np.int64) + 1)
    tied = score == score.max(axis=1, keepdims=True)
    shape = action_shape or (g.shape[1],)
    coords = np.stack(np.unravel_index(np.arange(g.shape[1]), shape), axis=-1).astype(float)
    centre = (tied @ coords) / tied.sum(axis=1, keepdims=True)
    distance = ((coords[None, :, :] - centre[:, None, :]) ** 2).sum(axis=-1)
    index = np.argmin(np.where(tied, distance, np.inf), axis=1)
    return index, np.take_along_axis(g, index[:, None], axis=1)[:, 0].astype(np.int64)


def cell_corners(states: np.ndarray, values: tuple[np.ndarray, ...]) -> np.ndarray:
    """(N, 2^d) flat state-grid indices of the corners of each state's cell (a state on a node,
    within NODE_TOLERANCE, needs that node only on that axis); n_S where outside the grid."""
    dims = [len(v) for v in values]
    n_states = int(np.prod(dims))
    lower, upper, outside = [], [], np.zeros(len(states), bool)
    for k, axis in enumerate(values):
        first, h = axis[0], axis[1] - axis[0]
        u = (states[:, k] - first) / h
        nearest = np.rint(u)
        node = first + nearest * h
        on = np.abs(states[:, k] - node) <= NODE_TOLERANCE * np.maximum(np.abs(node), h)
        lo = np.where(on, nearest, np.floor(u))
        hi = np.where(on, nearest, lo + 1)
        outside |= ~np.isfinite(u) | ~(lo >= 0) | ~(hi <= dims[k] - 1)
        lower.append(np.where(outside, 0, lo).astype(np.int64))
        upper.append(np.where(outside, 0, hi).astype(np.int64))
    out = np.empty((len(states), 2 ** len(values)), dtype=np.int64)
    for c, bits in enumerate(itertools.product((0, 1), repeat=len(values))):
        flat = np.zeros(len(states), dtype=np.int64)
        for k, bit in enumerate(bits):
            flat = flat * dims[k] + (upper[k] if bit else lower[k])
        out[:, c] = np.where(outside, n_states, flat)
    return out


def save(policy: RobustPolicy, path: str) -> None:
    """The tables and axes as one npz (numpy only)."""
    np.savez_compressed(
        path, guarantee=policy.guarantee, successor_margin=policy.successor_margin,
        state_names=np.array(policy.state_names), action_names=np.array(policy.action_names),
        **{f"state_values_{i}": v for i, v in enumerate(policy.state_values)},
        **{f"action_values_{i}": v for i, v in enumerate(policy.action_values)})


def load(path: str) -> RobustPolicy:
    """A policy written by :func:`save`."""
    with np.load(path) as f:
        names = [str(n) for n in f["state_names"]], [str(n) for n in f["action_names"]]
        return RobustPolicy(tuple(f[f"state_values_{i}"] for i in range(len(names[0]))),
                            tuple(f[f"action_values_{i}"] for i in range(len(names[1]))),
                            f["guarantee"], f["successor_margin"], tuple(names[0]),
                            tuple(names[1]))


RobustPolicy.load = staticmethod(load)  # type: ignore[attr-defined]
