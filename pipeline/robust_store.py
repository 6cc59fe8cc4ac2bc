"""Robust-set and noise-threshold stores, computed from the viable sets and the transition map.

One store per (viable store, mode, noise box) holding Q_R and S_R; the noise box enters the
key as the half-widths in grid nodes (what determines the content), so two noise levels that
select the same nodes share a store. One store per (viable store, mode) holds the robustness
margin K of every state and the threshold (its maximum). Computed block by block
(:class:`pipeline.map_blocks.MapBlocks`): the margin is one greatest fixed point per mode,
and every box of the same number of nodes on each action axis is then one pass from it
(S_R = {K >= m}); any other box is its own fixed point, started from the Q_R of the largest
box computed before it that it contains (Q_R shrinks as the box grows).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline import cache
from pipeline.cache import ArraySpec, StoreRef
from pipeline.config import RunSpec
from pipeline.map_blocks import MapBlocks
from pipeline.stages.blocks import total
from pipeline.stages.grid import Grid
from pipeline.stages.margin import margin_blocks, robust_from_margin, threshold_from_margin
from pipeline.stages.robust import Mode, half_widths, robust_blocks
from pipeline.stages.viable import viable_from_kernel
from pipeline.viable_store import ViableResult, coordinate_specs

STAGE = "robust"
VERSION = "3"  # 2: crc32c checksums on every chunk; 3: blocked, counts in the attributes
THRESHOLD_STAGE = "threshold"
THRESHOLD_VERSION = "2"  # 2: the margin K of every state beside the threshold


def robust_ref(spec: RunSpec, viable: StoreRef, mode: Mode, eta: tuple[float, ...]) -> StoreRef:
    """The robust store of one mode and noise box (keyed by the noise box's grid nodes)."""
    widths = half_widths(eta, tuple(a.spacing for a in Grid(spec.axes).action_axes))
    key = cache.store_key(STAGE, VERSION, {"viable": viable.key, "mode": mode,
                                           "half_widths": list(widths)})
    return cache.store_ref(spec.store_root, STAGE, spec.model, key)


def threshold_ref(spec: RunSpec, viable: StoreRef, mode: Mode) -> StoreRef:
    """The margin and threshold store of one mode."""
    key = cache.store_key(THRESHOLD_STAGE, THRESHOLD_VERSION, {"viable": viable.key,
                                                               "mode": mode})
    return cache.store_ref(spec.store_root, THRESHOLD_STAGE, spec.model, key)


@dataclass(frozen=True)
class RobustLevel:
    """One mode and noise box: its store and the state-sized results."""

    ref: StoreRef
    mode: Mode
    eta: tuple[float, ...]
    half_widths: tuple[int, ...]
    s_r: np.ndarray  #: S_R = proj(Q_R), bool, state shape
    q_r_count: int  #: |Q_R|
    iterations: int  #: of its fixed point, from its start (0: one pass from the margin)
    reused: bool


class SetSource:
    """Q_V of one map as blocks, made from its corners and S_V on first use (Q_V =
    lookup(S_V) exactly: a failing pair looks up nothing)."""

    def __init__(self, blocks: MapBlocks, viable: ViableResult, q_v: list[Any] | None) -> None:
        self.blocks, self.viable, self._q_v = blocks, viable, q_v

    @property
    def q_v(self) -> list[Any]:
        if self._q_v is None:
            self._q_v = self.blocks.ex.map(viable_from_kernel, self.blocks.corners,
                                           s=self.viable.s_v)
        return self._q_v


def robust_level(spec: RunSpec, source: SetSource, mode: Mode, eta: tuple[float, ...],
                 warm: list[Any] | None, config: dict[str, Any],
                 margin: np.ndarray | None = None) -> tuple[RobustLevel, list[Any] | None]:
    """Reuse or compute Q_R / S_R of one mode and noise box: in one pass from the mode's
    ``margin`` if the box has the same number of nodes on every axis, else as a fixed point
    from ``warm`` (a superset of its Q_R within Q_V; None: Q_V). Returns the level and its Q_R
    blocks when computed."""
    grid = Grid(spec.axes)
    widths = half_widths(eta, tuple(a.spacing for a in grid.action_axes))
    ref = robust_ref(spec, source.viable.ref, mode, eta)
    if cache.is_usable(ref.url) and not spec.force:
        g = cache.open_group(ref.url)
        return RobustLevel(ref, mode, eta, widths, g["S_R"][...], int(g.attrs["Q_R"]),
                           int(g.attrs["iterations"]), True), None
    blocks = source.blocks
    if margin is not None and len(set(widths)) == 1:
        q_r, s_r = robust_from_margin(blocks.ex, blocks.corners, source.q_v, margin, widths,
                                      mode)
        iterations = 0
    else:
        q_r, s_r, iterations = robust_blocks(blocks.ex, blocks.rows, blocks.corners,
                                             source.q_v, source.q_v if warm is None else warm,
                                             widths, grid.n_state, mode)
    level = RobustLevel(ref, mode, eta, widths, s_r, total(blocks.ex, q_r), iterations, False)
    sdims = [a.name for a in grid.state_axes]
    coords = coordinate_specs(grid)
    arrays = {name: a for name, (a, _) in coords.items()}
    arrays["Q_R"] = ArraySpec(list(grid.names), grid.shape, "bool", blocks.chunks(),
                              {"description": f"Q_R ({mode}): robust pairs"})
    arrays["S_R"] = ArraySpec(sdims, s_r.shape, "bool",
                              attrs={"description": f"S_R = proj(Q_R) ({mode})"})
    attrs = {"model": spec.model, "mode": mode, "half_widths": list(widths), "eta": list(eta),
             "eta_units": [a.unit for a in grid.action_axes], "iterations": iterations,
             "Q_R": level.q_r_count, "upstream": {"viable": source.viable.ref.url},
             "config": config}
    with cache.derived_store(ref, arrays, attrs) as group:
        if group is not None:
            for name, (_, values) in coords.items():
                group[name][...] = values
            group["S_R"][...] = s_r
            blocks.write(q_r, ref.url, "Q_R")
    return level, q_r


def ensure_margin(spec: RunSpec, source: SetSource, mode: Mode
                  ) -> tuple[np.ndarray, dict[str, Any], bool]:
    """Reuse or compute the robustness margin K of ``mode`` (per state: the largest number of
    action nodes per side of the noise box under which it is in S_R; -1 off S_V) and the noise
    threshold, its maximum, in the action axis' unit: (K, threshold, reused)."""
    grid = Grid(spec.axes)
    ref = threshold_ref(spec, source.viable.ref, mode)
    if cache.is_usable(ref.url) and not spec.force:
        g = cache.open_group(ref.url)
        return g["margin"][...], dict(g.attrs["threshold"]), True
    blocks = source.blocks
    margin, iterations = margin_blocks(blocks.ex, blocks.rows, blocks.corners, source.q_v,
                                       source.viable.s_v, grid.shape[grid.n_state:], mode,
                                       source.viable.viable_actions, spec.blocks.points)
    t = threshold_from_margin(margin, iterations)
    spacing = grid.action_axes[0].spacing  # the same multiple of every axis' spacing
    result = {"last_nonempty": None if t.last_nonempty is None else t.last_nonempty * spacing,
              "first_empty": t.first_empty * spacing, "last_nonempty_nodes": t.last_nonempty,
              "first_empty_nodes": t.first_empty, "spacing": spacing,
              "unit": grid.action_axes[0].unit, "margin_iterations": t.iterations,
              # several action axes: the same number of nodes on each, in each axis' unit
              "last_nonempty_per_axis": None if t.last_nonempty is None else {
                  a.name: t.last_nonempty * a.spacing for a in grid.action_axes}}
    coords = coordinate_specs(grid)
    arrays = {a.name: coords[a.name][0] for a in grid.state_axes}
    arrays["margin"] = ArraySpec([a.name for a in grid.state_axes], margin.shape, "int32",
                                 attrs={"description": f"robustness margin K ({mode}): the "
                                        "largest m with the state in S_R(m nodes per side "
                                        "on every action axis); -1 off S_V"})
    attrs = {"model": spec.model, "mode": mode, "threshold": result,
             "upstream": {"viable": source.viable.ref.url}}
    with cache.derived_store(ref, arrays, attrs) as group:
        if group is not None:
            for a in grid.state_axes:
                group[a.name][...] = coords[a.name][1]
            group["margin"][...] = margin
    return margin, result, False


@dataclass
class RobustResults:
    rows: list[dict[str, Any]]  #: one per (mode, eta): sizes and the store
    thresholds: dict[str, dict[str, Any]]  #: per mode
    sets: dict[tuple[str, Any], RobustLevel]  #: per (mode, eta) (eta: a float, or a box)
    status: dict[str, Any]


def robust_levels(spec: RunSpec, source: SetSource, mode: Mode,
                  boxes: list[tuple[float, ...]], config: dict[str, Any],
                  margin: np.ndarray | None = None) -> list[RobustLevel]:
    """The levels of one mode (in the order given): from the margin where it covers the box,
    the others from small to large boxes."""
    spacing = tuple(a.spacing for a in Grid(spec.axes).action_axes)
    order = sorted(range(len(boxes)), key=lambda i: half_widths(boxes[i], spacing))
    done: list[tuple[tuple[int, ...], list[Any]]] = []  # computed Q_R blocks by half-widths
    out: dict[int, RobustLevel] = {}
    for i in order:
        widths = half_widths(boxes[i], spacing)
        inside = [(w, q) for w, q in done if all(a <= b for a, b in zip(w, widths, strict=True))]
        warm = max(inside, key=lambda wq: sum(wq[0]))[1] if inside else None
        out[i], q_r = robust_level(spec, source, mode, boxes[i], warm, config, margin)
        if q_r is not None:
            done = [(w, q) for w, q in done if not all(  # keep only what may still warm
                a <= b for a, b in zip(w, widths, strict=True))] + [(widths, q_r)]
    return [out[i] for i in range(len(boxes))]


def robust_stage(spec: RunSpec, source: SetSource, config: dict[str, Any]) -> RobustResults:
    """All configured noise levels and modes, and the thresholds."""
    t0 = time.perf_counter()
    grid = Grid(spec.axes)
    rows, by_level = [], {}
    n_q, n_s = source.viable.counts["Q"], source.viable.counts["S"]
    boxes = [(eta,) for eta in spec.robust.eta_deg] + [tuple(b) for b in spec.robust.boxes]
    spacing = tuple(a.spacing for a in grid.action_axes)
    even = any(len(set(half_widths(b, spacing))) == 1 for b in boxes)
    levels, thresholds, reused, total_stores = [], {}, 0, 0
    for mode in spec.robust.modes:
        margin = None
        if spec.robust.threshold or even:  # the margin: every even box in one pass each
            margin, thresholds[mode], was_reused = ensure_margin(spec, source, mode)
            reused += was_reused
            total_stores += 1
        levels += robust_levels(spec, source, mode, boxes, config, margin)
    if not spec.robust.threshold:
        thresholds = {}
    for lv in levels:
        q, s = lv.q_r_count, int(lv.s_r.sum())
        row = {"mode": lv.mode, "Q_R": q, "S_R": s, "Q_R/Q": q / n_q, "S_R/S": s / n_s,
               "store": lv.ref.url}
        if len(lv.eta) == 1:  # a single (angle) action: levels in degrees, as in the paper
            by_level[(lv.mode, lv.eta[0])] = lv
            row.update({"eta_deg": lv.eta[0], "half_width": lv.half_widths[0],
                        "eta_grid_deg": lv.half_widths[0] * grid.action_axes[0].spacing})
        else:
            by_level[(lv.mode, lv.eta)] = lv
            row.update({"eta": list(lv.eta), "eta_units": [a.unit for a in grid.action_axes],
                        "half_widths": list(lv.half_widths)})
        rows.append(row)
    reused += sum(lv.reused for lv in levels)
    total_stores += len(levels)
    action = "reused" if total_stores and reused == total_stores else "computed"
    why = (f"{reused} of {total_stores} stores reused" if total_stores
           else "no noise levels configured")
    return RobustResults(rows, thresholds, by_level,
                         {"action": action, "why": why, "seconds": time.perf_counter() - t0})
