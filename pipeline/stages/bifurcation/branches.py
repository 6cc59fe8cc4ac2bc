"""The fixed points of :mod:`.algorithm` as the figures and the report read them: the columns
of several blocks joined, the branches of stable and unstable limit cycles over the action
(joined at their folds), and the action range in which a stable fixed point exists."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.stages.bifurcation.algorithm import FixedPoints


def concatenate(parts: list[tuple[int, FixedPoints]]) -> FixedPoints:
    """The fixed points of consecutive column blocks (first column, the block's fixed points
    with block-local columns) as those of the whole map."""
    names = ("column", "alpha", "s", "slope", "stable", "residual")
    if not parts:
        return FixedPoints(*(np.empty(0, dtype=np.int64 if f == "column" else
                                      bool if f == "stable" else float) for f in names))
    joined = {f: np.concatenate([getattr(fp, f) for _, fp in parts]) for f in names}
    joined["column"] = np.concatenate([fp.column + first for first, fp in parts])
    offsets = np.cumsum([0] + [len(fp) for _, fp in parts[:-1]])
    joined["fold_alpha"] = np.concatenate([fp.fold_alpha for _, fp in parts])
    joined["fold_s"] = np.concatenate([fp.fold_s for _, fp in parts])
    joined["fold_ends"] = np.concatenate([fp.fold_ends + k for k, (_, fp) in
                                          zip(offsets, parts, strict=True)]).astype(np.int64)
    joined["fold_arc"] = np.concatenate([fp.fold_arc for _, fp in parts])
    return FixedPoints(**joined)


def stable_alpha_range(fp: FixedPoints, scale: float = 180 / np.pi
                       ) -> tuple[float, float] | None:
    """(min, max) action with a stable fixed point, times ``scale`` (SI to the action's
    config unit; default radians to degrees), or None if there is none."""
    a = fp.alpha[fp.stable]
    if not len(a):
        return None
    return float(a.min() * scale), float(a.max() * scale)


def branches(fp: FixedPoints, max_jump: float, max_gap: int = 2) -> np.ndarray:
    """Branch label per fixed point: roots of nearby columns with s* within max_jump joined."""
    label = np.full(len(fp), -1, dtype=np.int64)
    ends: list[tuple[int, float]] = []  # per branch label: (last column, last s*)
    for c in np.unique(fp.column):
        here = np.flatnonzero(fp.column == c)
        open_ = [b for b, (last, _) in enumerate(ends) if 0 < c - last <= max_gap]
        pairs = sorted((abs(fp.s[i] - ends[b][1]), i, b) for i in here for b in open_)
        taken: set[int] = set()
        for dist, i, b in pairs:  # greedy matching, nearest first
            if dist <= max_jump and label[i] < 0 and b not in taken:
                label[i] = b
                taken.add(b)
        for i in here:
            if label[i] < 0:
                label[i] = len(ends)
                ends.append((c, fp.s[i]))
            else:
                ends[label[i]] = (c, fp.s[i])
    return label


def stability_runs(stable: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs [start, stop) of equal stability, each extended by one point to join."""
    cut = np.flatnonzero(np.diff(stable.astype(np.int8))) + 1
    bounds = np.r_[0, cut, len(stable)]
    return [(int(a), int(min(b + 1, len(stable))), bool(stable[a]))
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


class FoldJoin(NamedTuple):
    """Two branch ends (fixed-point indices, i lower in s) that meet at a fold: along the
    located fold's arc (FixedPoints.fold_arc: (alpha [rad], s), from i through the fold to
    j), or, where the fold was not located (None), directly."""

    i: int
    j: int
    arc: np.ndarray | None = None


def _folds(fp: FixedPoints, label: np.ndarray, max_jump: float,
           taken: set[int]) -> list[FoldJoin]:
    """Pairs of branch ends in the same column within max_jump (not in ``taken``): the two
    sides of a fold that :func:`complete_folds` did not locate."""
    ends = []
    for b in np.unique(label):
        idx = np.flatnonzero(label == b)
        ends += [idx[np.argmin(fp.column[idx])], idx[np.argmax(fp.column[idx])]]
    pairs, used = [], set(taken)
    for k, i in enumerate(ends):
        for j in ends[k + 1:]:
            if (label[i] != label[j] and fp.column[i] == fp.column[j] and i not in used
                    and j not in used and abs(fp.s[i] - fp.s[j]) <= max_jump):
                pairs.append(FoldJoin(int(i), int(j)))
                used |= {i, j}
    return pairs


def limit_cycle_branches(fp: FixedPoints, s_values: np.ndarray, n_alpha: int
                         ) -> tuple[np.ndarray, list[FoldJoin]]:
    """Branch labels and folds as the figures draw them (roots within 5% of the s range):
    the located folds of ``fp``, and same-column branch ends close in s where none was."""
    max_jump = 0.05 * (s_values[-1] - s_values[0])
    label = branches(fp, max_jump, max_gap=max(2, n_alpha // 50))  # bridge lost roots
    located = [FoldJoin(int(i), int(j), arc) for (i, j), arc in
               zip(fp.fold_ends, fp.fold_arc, strict=True)]
    taken = {k for f in located for k in (f.i, f.j)}
    return label, located + _folds(fp, label, max_jump, taken)
