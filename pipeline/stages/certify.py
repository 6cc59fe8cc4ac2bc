"""The certificate of a refined map: filled points whose successor interval could change a set.

For an ambiguous filled point p (:class:`pipeline.stages.refine.Ambiguity`) and a state set
S, lo(S)(p) = AND of S over every node of every cell p's successor could lie in, hi(S)(p) =
AND over the nodes all those cells share (what the snapped successor looks up). The map's
sets are the dense grid's when, at the sets computed from the map itself,

* the robustness margin K of each mode (K >= m  <=>  s in S_R(m nodes per side), K >= 0  <=>
  s in S_V; -1 outside): min K over the union = min K over the common nodes, which makes
  lo = hi for S_V, for every S_R(m) and for v(s, a) of the margin's operator, hence for
  Q_V, every robust set of equal half-widths, the margins and both thresholds;
* with several action axes, S_R of each of ``boxes`` (half-widths per axis) in each mode:
  lo(S_R) = hi(S_R).

A point failing a check is returned: simulating it can only make the map more exact.
"""

from __future__ import annotations

import numpy as np

from pipeline.stages.blocks import LocalExecutor
from pipeline.stages.lookup import successor_corners
from pipeline.stages.margin import margin_blocks
from pipeline.stages.refine import Ambiguity
from pipeline.stages.robust import MODES, robust_sets
from pipeline.stages.viable import viable_sets


class Certifier:
    """:data:`pipeline.stages.refine.Certify` for the sets of the pipeline: S_V, both modes'
    margins, the S_R of ``boxes``; keeps the map's successor corners between calls and
    recomputes them only where the map changed."""

    def __init__(self, state_values: list[np.ndarray],
                 boxes: tuple[tuple[int, ...], ...] = ()) -> None:
        self.state_values, self.boxes = state_values, boxes
        self.n_states = int(np.prod([len(v) for v in state_values]))
        self.corners: np.ndarray | None = None

    def _corners(self, outcome: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        corners = successor_corners(next_state, self.state_values)
        corners[outcome != 0] = self.n_states
        return corners.astype(np.int32) if self.n_states < 2**31 - 1 else corners

    def __call__(self, outcome: np.ndarray, next_state: np.ndarray, amb: Ambiguity,
                 changed: np.ndarray | None) -> np.ndarray:
        if self.corners is None or changed is None:
            self.corners = self._corners(outcome, next_state)
        else:
            d, c = next_state.shape[-1], self.corners.shape[-1]
            self.corners.reshape(-1, c)[changed] = self._corners(
                outcome.ravel()[changed], next_state.reshape(-1, d)[changed])
        return unsure_points(outcome, self.corners, amb, len(self.state_values), self.boxes)


def unsure_points(outcome: np.ndarray, corners: np.ndarray, amb: Ambiguity, n_state: int,
                  boxes: tuple[tuple[int, ...], ...] = ()) -> np.ndarray:
    """(m,) bool: the ambiguous points of ``amb`` at which a set of the map (S_V, both modes'
    margins, the S_R of ``boxes``) could differ from the dense grid's; ``corners``: the
    map's successor corners (failing pairs: the outside index)."""
    unsure = np.zeros(len(amb.index), dtype=bool)
    if not len(amb.index):
        return unsure
    v = viable_sets(outcome, corners, n_state)
    whole = [slice(0, outcome.shape[0])]
    for mode in MODES:
        k, _ = margin_blocks(LocalExecutor(), whole, [corners], [v.q_v], v.s_v,
                             outcome.shape[n_state:], mode)
        k_pad = np.append(k.ravel(), -1)
        unsure |= k_pad[amb.union].min(axis=1) != k_pad[amb.common].min(axis=1)
        for widths in boxes:
            s_r = np.append(robust_sets(v.q_n, v.q_v, corners, n_state, widths, mode).s_r.ravel(),
                            False)
            unsure |= s_r[amb.common].all(axis=1) & ~s_r[amb.union].all(axis=1)
    return unsure
