"""The state functions a refined map is certified against (docs/method.md, 'Edge refinement').

For an ambiguous filled point p (:class:`pipeline.stages.refine.Ambiguity`) and a state set
S, lo(S)(p) = AND of S over every node of every cell p's successor could lie in, hi(S)(p) =
AND over the nodes all those cells share (what the snapped successor looks up). The map's
sets are the dense grid's when lo = hi at every such point, at the sets computed from the
map itself (:func:`pipeline.stages.refine.certificate`), for

* the robustness margin K of each mode (K >= m  <=>  s in S_R(m nodes per side), K >= 0  <=>
  s in S_V; -1 outside): min K over the union = min K over the common nodes makes lo = hi
  for S_V, for every S_R(m) and for v(s, a) of the margin's operator, hence for Q_V, every
  robust set of equal half-widths, the margins and both thresholds;
* with several action axes, S_R of each of ``boxes`` (half-widths per axis) in each mode, as
  0 (in) / -1 (out).

Each function is padded with -1 at the outside index n_S (a successor off the grid is in no
set).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.stages.blocks import Executor, LocalExecutor
from pipeline.stages.lookup import successor_corners
from pipeline.stages.margin import _level, margin_blocks
from pipeline.stages.robust import MODES, erode, robust_blocks
from pipeline.stages.viable import viable_blocks


def _count_actions(q: np.ndarray, n_state: int) -> np.ndarray:
    return q.sum(axis=tuple(range(n_state, q.ndim)), dtype=np.int64)


def state_functions(ex: Executor, rows: Sequence[slice], corners: Sequence[Any],
                    q_n: Sequence[Any], n_state: int, action_shape: tuple[int, ...],
                    boxes: tuple[tuple[int, ...], ...] = (), points: int | None = None
                    ) -> list[np.ndarray]:
    """The padded state functions of the map given as row blocks (their successor corners
    and Q_N): K of each mode, then S_R of each box per mode (int32, n_S + 1 entries)."""
    q_v, _, s_v, _ = viable_blocks(ex, rows, corners, q_n, n_state)
    actions = np.concatenate(ex.gather(ex.map(_count_actions, q_v, n_state=n_state)), axis=0)
    out = []
    for mode in MODES:
        k, _ = margin_blocks(ex, rows, corners, q_v, s_v, action_shape, mode, actions, points)
        out.append(k)
        for widths in boxes:
            _, s_r, _ = robust_blocks(ex, rows, corners, q_v, q_v, widths, n_state, mode)
            out.append(np.where(s_r, 0, -1))
    return [np.append(f.ravel(), -1).astype(np.int32) for f in out]


class MapFunctions:
    """:data:`pipeline.stages.refine.Functions` of a map held in memory; keeps its successor
    corners between calls and recomputes them only where the map changed."""

    def __init__(self, state_values: list[np.ndarray],
                 boxes: tuple[tuple[int, ...], ...] = ()) -> None:
        self.state_values, self.boxes = state_values, boxes
        self.n_states = int(np.prod([len(v) for v in state_values]))
        self.corners: np.ndarray | None = None

    def _corners(self, outcome: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        corners = successor_corners(next_state, self.state_values)
        corners[outcome != 0] = self.n_states
        return corners.astype(np.int32) if self.n_states < 2**31 - 1 else corners

    def __call__(self, outcome: np.ndarray, next_state: np.ndarray,
                 changed: np.ndarray | None) -> list[np.ndarray]:
        if self.corners is None or changed is None:
            self.corners = self._corners(outcome, next_state)
        else:
            d, c = next_state.shape[-1], self.corners.shape[-1]
            self.corners.reshape(-1, c)[changed] = self._corners(
                outcome.ravel()[changed], next_state.reshape(-1, d)[changed])
        n_state = len(self.state_values)
        return state_functions(LocalExecutor(), [slice(0, outcome.shape[0])], [self.corners],
                               [outcome == 0], n_state, outcome.shape[n_state:], self.boxes)


def keeps_fixed_point(corners: np.ndarray, q_n: np.ndarray, functions: list[np.ndarray],
                      affected: np.ndarray, first_state: int, n_state: int,
                      boxes: tuple[tuple[int, ...], ...] = ()) -> bool:
    """Whether the state functions of the map before some points were simulated are still
    a fixed point of the sets' operators on the map now, checked on one row block (its
    successor corners now, its Q_N; ``affected``: its states with a changed pair, bool).

    Simulating a point only lowers its lookups, so each operator now is below the one the
    functions are the greatest fixed point of; if they are also a fixed point of the operator
    now, they are its greatest (docs/method.md, 'Edge refinement'). Only rows with a changed
    pair can differ: per mode, K(s) <= best(s; K) (invariant: a box of K(s) nodes per side,
    inside the grid, with v >= K(s) on it; one_step: an action with v >= K(s) whose box of
    K(s) lies in Q_V), and per box, proj F(S_R) = S_R."""
    states = np.flatnonzero(affected)
    if not len(states):
        return True
    rows = corners.reshape(affected.size, -1, corners.shape[-1])[states]
    action_shape = q_n.shape[n_state:]
    q = q_n.reshape(affected.size, -1)[states].reshape(len(states), *action_shape)
    rows = rows.reshape(len(states), *action_shape, corners.shape[-1])
    s_v = np.append(functions[0][:-1] >= 0, False)
    q_v = q & s_v[rows].all(axis=-1)
    per_mode = len(functions) // len(MODES)
    for i, mode in enumerate(MODES):
        k = functions[i * per_mode]
        m = k[first_state + states]
        v = np.where(q_v, k[rows].min(axis=-1), -1)
        for level in np.unique(m[m >= 0]):
            at = m == level
            w = (int(level),) * len(action_shape)
            good = v[at] >= level
            if mode == "invariant":
                ok = erode(good, w, 1)
            else:
                ok = good & erode(q_v[at], w, 1)
            if not ok.reshape(int(at.sum()), -1).any(axis=1).all():
                return False
        for j, widths in enumerate(boxes):
            s_r = functions[i * per_mode + 1 + j][:-1] >= 0
            q_r = _level(rows, q_v, s_r, widths, 1, mode)
            if not np.array_equal(q_r.reshape(len(states), -1).any(axis=1),
                                  s_r[first_state + states]):
                return False
    return True
