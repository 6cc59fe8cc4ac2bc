"""Robust-set and noise-threshold stores, computed from the viable sets and the transition map.

One store per (viable store, mode, noise box) holding Q_R and S_R; the noise box enters the
key as the half-widths in grid nodes (what determines the content), so two noise levels that
select the same nodes share a store. One store per (viable store, mode) holds the robustness
margin K of every state and the threshold (its maximum). Computed block by block
(:class:`pipeline.execution.map_blocks.MapBlocks`): the margin is one greatest fixed point per mode,
and every box of the same number of nodes on each action axis is then one pass from it
(S_R = {K >= m}); any other box is its own fixed point, started from the Q_R of the largest
box computed before it that it contains (Q_R shrinks as the box grows).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import zarr

from pipeline.algorithms.blocks import total
from pipeline.algorithms.grid import Grid
from pipeline.config.spec import RunSpec
from pipeline.execution.map_blocks import MapBlocks
from pipeline.execution.progress import Progress
from pipeline.execution.threads import thread_pool
from pipeline.figures import labels
from pipeline.stages.robust.algorithm import Mode, half_widths, robust_blocks
from pipeline.stages.robust.margin import (
    PairBlocks,
    margin_blocks,
    pair_blocks,
    robust_from_margin,
    threshold_from_margin,
)
from pipeline.stages.viable.algorithm import viable_from_kernel
from pipeline.stages.viable.store import ViableResult
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs, Status, StoreContext, ensure, inputs_ref, stage_ref


def robust_inputs(viable: StoreRef, transition: StoreRef, mode: Mode,
                  widths: tuple[int, ...]) -> Inputs:
    """What Q_R of one mode and noise box reads: Q_V (from S_V and the map's corners); the
    noise box enters as its half-widths in grid nodes (what decides the content)."""
    return Inputs({"viable": viable, "transition": transition},
                  {"mode": mode, "half_widths": list(widths)})


def margin_inputs(viable: StoreRef, transition: StoreRef, mode: Mode) -> Inputs:
    """What the robustness margin of one mode reads: Q_V and the map's corners."""
    return Inputs({"viable": viable, "transition": transition}, {"mode": mode})


def robust_ref(at: StoreContext, grid: Grid, viable: StoreRef, transition: StoreRef,
               mode: Mode, eta: tuple[float, ...]) -> StoreRef:
    """The robust store of one mode and noise box (keyed by the noise box's grid nodes)."""
    widths = half_widths(eta, tuple(a.spacing for a in grid.action_axes))
    return inputs_ref(RobustLevelStage.name, RobustLevelStage.version,
                      robust_inputs(viable, transition, mode, widths), at)


def threshold_ref(at: StoreContext, viable: StoreRef, transition: StoreRef,
                  mode: Mode) -> StoreRef:
    """The margin and threshold store of one mode."""
    return inputs_ref(MarginStage.name, MarginStage.version,
                      margin_inputs(viable, transition, mode), at)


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
    #: Q_R as the map's blocks when computed by this run (None when read back)
    q_r: list[Any] | None = field(default=None, repr=False, compare=False)


class SetSource:
    """Q_V of one map as blocks, made from its corners and S_V on first use (Q_V =
    lookup(S_V) exactly: a failing pair looks up nothing); with one action axis, its pair
    blocks (both modes' margins start from them). Safe to share between the threads of
    :func:`robust_sets`: each is made once."""

    def __init__(self, blocks: MapBlocks, viable: ViableResult) -> None:
        self.blocks, self.viable, self._q_v = blocks, viable, viable.q_v
        self._pairs: dict[int, PairBlocks] = {}
        self._lock = threading.Lock()

    @property
    def q_v(self) -> list[Any]:
        with self._lock:
            if self._q_v is None:
                self._q_v = self.blocks.ex.map(viable_from_kernel, self.blocks.corners,
                                               s=self.viable.s_v)
            return self._q_v

    def pairs(self, points: int) -> PairBlocks:
        """Q_V's pairs in groups of up to ``points`` viable pairs (one action axis)."""
        q_v = self.q_v
        with self._lock:
            if points not in self._pairs:
                b = self.blocks
                self._pairs[points] = pair_blocks(b.ex, b.rows, b.corners, q_v,
                                                  self.viable.s_v.size,
                                                  self.viable.viable_actions, points)
            return self._pairs[points]


@dataclass(frozen=True, eq=False)
class RobustLevelStage:
    """Q_R of one mode and noise box: in one pass from the mode's ``margin`` (S_R = {K >= m})
    if the box has the same number of nodes m on every axis, else the greatest fixed point
    from ``warm`` (a superset of Q_R within Q_V; None: Q_V)."""

    source: SetSource
    mode: Mode
    eta: tuple[float, ...]
    warm: list[Any] | None = None
    margin: np.ndarray | None = None

    name: ClassVar[str] = "robust"
    #: 2: crc32c checksums on every chunk; 3: blocked, counts in the attributes; 4: labelled
    #: for a plain xr.open_zarr (units and long_name on every array, <angle>_deg coordinates)
    version: ClassVar[str] = "4"

    @property
    def grid(self) -> Grid:
        return self.source.blocks.grid

    @property
    def widths(self) -> tuple[int, ...]:
        return half_widths(self.eta, tuple(a.spacing for a in self.grid.action_axes))

    def inputs(self) -> Inputs:
        return robust_inputs(self.source.viable.ref, self.source.blocks.ref, self.mode,
                             self.widths)

    def compute(self, ref: StoreRef) -> RobustLevel:
        source, blocks, widths = self.source, self.source.blocks, self.widths
        if self.margin is not None and len(set(widths)) == 1:
            q_r, s_r = robust_from_margin(blocks.ex, blocks.corners, source.q_v, self.margin,
                                          widths, self.mode)
            iterations = 0
        else:
            q_r, s_r, iterations = robust_blocks(
                blocks.ex, blocks.rows, blocks.corners, source.q_v,
                source.q_v if self.warm is None else self.warm, widths, self.grid.n_state,
                self.mode)
        return RobustLevel(ref, self.mode, self.eta, widths, s_r, total(blocks.ex, q_r),
                           iterations, q_r)

    def layout(self, r: RobustLevel) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        grid = self.grid
        arrays = {name: a for name, (a, _) in labels.axis_coordinates(grid.axes).items()}
        arrays["Q_R"] = ArraySpec(list(grid.names), grid.shape, "bool",
                                  self.source.blocks.chunks(),
                                  {"long_name": f"Q_R ({r.mode}): robust state-action pairs",
                                   "units": labels.DIMENSIONLESS})
        arrays["S_R"] = ArraySpec([a.name for a in grid.state_axes], r.s_r.shape, "bool",
                                  attrs={"long_name": f"S_R = proj(Q_R) ({r.mode})",
                                         "units": labels.DIMENSIONLESS})
        attrs = {"mode": r.mode, "half_widths": list(r.half_widths), "eta": list(r.eta),
                 "eta_units": [a.unit for a in grid.action_axes],
                 "iterations": r.iterations, "Q_R": r.q_r_count}
        return arrays, attrs

    def write(self, group: zarr.Group, ref: StoreRef, r: RobustLevel) -> None:
        for name, (_, values) in labels.axis_coordinates(self.grid.axes).items():
            group[name][...] = values
        group["S_R"][...] = r.s_r
        self.source.blocks.write(r.q_r, ref.url, "Q_R")

    def read(self, ref: StoreRef) -> RobustLevel:
        g = cache.open_group(ref.url)
        return RobustLevel(ref, self.mode, self.eta, self.widths, g["S_R"][...],
                           int(g.attrs["Q_R"]), int(g.attrs["iterations"]))


@dataclass(frozen=True)
class Margin:
    """The robustness margin K of one mode and its noise threshold."""

    margin: np.ndarray  #: per state: the largest m with the state in S_R(m nodes); -1 off S_V
    threshold: dict[str, Any]  #: the threshold max K, in nodes and in the action axes' units


@dataclass(frozen=True, eq=False)
class MarginStage:
    """K(s) = max {m : s in S_R(m nodes per side on every action axis)}, and the noise
    threshold max_s K(s) (in the action axis' unit)."""

    source: SetSource
    mode: Mode
    block_pairs: int  #: viable pairs per task (one action axis)

    name: ClassVar[str] = "threshold"
    #: 2: the margin K of every state beside the threshold; 3: labelled for a plain
    #: xr.open_zarr (units and long_name on every array, <angle>_deg coordinates)
    version: ClassVar[str] = "3"

    def inputs(self) -> Inputs:
        return margin_inputs(self.source.viable.ref, self.source.blocks.ref, self.mode)

    def compute(self, ref: StoreRef) -> Margin:
        source, blocks = self.source, self.source.blocks
        grid = blocks.grid
        actions = grid.shape[grid.n_state:]
        margin, iterations = margin_blocks(
            blocks.ex, blocks.rows, blocks.corners, source.q_v, source.viable.s_v, actions,
            self.mode, pairs=source.pairs(self.block_pairs) if len(actions) == 1 else None)
        t = threshold_from_margin(margin, iterations)
        spacing = grid.action_axes[0].spacing  # the same multiple of every axis' spacing
        result = {"last_nonempty": None if t.last_nonempty is None else t.last_nonempty * spacing,
                  "first_empty": t.first_empty * spacing, "last_nonempty_nodes": t.last_nonempty,
                  "first_empty_nodes": t.first_empty, "spacing": spacing,
                  "unit": grid.action_axes[0].unit, "margin_iterations": t.iterations,
                  # several action axes: the same number of nodes on each, in each axis' unit
                  "last_nonempty_per_axis": None if t.last_nonempty is None else {
                      a.name: t.last_nonempty * a.spacing for a in grid.action_axes}}
        return Margin(margin, result)

    def layout(self, r: Margin) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        grid = self.source.blocks.grid
        arrays = {name: a for name, (a, _) in labels.axis_coordinates(grid.state_axes).items()}
        arrays["margin"] = ArraySpec([a.name for a in grid.state_axes], r.margin.shape, "int32",
                                     attrs={"long_name": f"robustness margin K ({self.mode}), "
                                            "in action nodes per side",
                                            "units": labels.DIMENSIONLESS,
                                            "description": f"robustness margin K ({self.mode}): "
                                            "the largest m with the state in S_R(m nodes per "
                                            "side on every action axis); -1 off S_V"})
        attrs = {"mode": self.mode, "threshold": r.threshold}
        return arrays, attrs

    def write(self, group: zarr.Group, ref: StoreRef, r: Margin) -> None:
        for name, (_, values) in labels.axis_coordinates(
                self.source.blocks.grid.state_axes).items():
            group[name][...] = values
        group["margin"][...] = r.margin

    def read(self, ref: StoreRef) -> Margin:
        g = cache.open_group(ref.url)
        return Margin(g["margin"][...], dict(g.attrs["threshold"]))


@dataclass
class RobustResults:
    rows: list[dict[str, Any]]  #: one per (mode, eta): sizes and the store
    thresholds: dict[str, dict[str, Any]]  #: per mode
    sets: dict[tuple[str, Any], RobustLevel]  #: per (mode, eta) (eta: a float, or a box)
    status: Status
    margin_stores: dict[str, str] = field(default_factory=dict)  #: per mode: K(s)'s store


#: noise levels of one mode computed at once from its margin: each is a few short passes over
#: the map's blocks, so several keep the workers busy between the driver's round trips
LEVEL_THREADS = 4


def robust_levels(at: StoreContext, source: SetSource, mode: Mode,
                  boxes: list[tuple[float, ...]], margin: np.ndarray | None = None
                  ) -> list[tuple[RobustLevel, Status]]:
    """The levels of one mode (in the order given): those the margin covers at once (each one
    pass from it, independent), the others from small to large boxes, each warm-started from
    the Q_R of the largest box computed before it that it contains (Q_R shrinks as the box
    grows). The returned levels hold no Q_R blocks (they are in the stores)."""
    spacing = tuple(a.spacing for a in source.blocks.grid.action_axes)
    widths = [half_widths(b, spacing) for b in boxes]
    order = sorted(range(len(boxes)), key=lambda i: widths[i])
    out: dict[int, tuple[RobustLevel, Status]] = {}

    def level(i: int, warm: list[Any] | None = None) -> tuple[RobustLevel, Status]:
        return ensure(RobustLevelStage(source, mode, boxes[i], warm, margin), at)

    if margin is not None:  # one level per store: a box of the same nodes reuses it after
        even = [i for i in order if len(set(widths[i])) == 1]
        first = list({widths[i]: i for i in reversed(even)}.values())
        with thread_pool(LEVEL_THREADS) as pool:
            out.update(zip(first, pool.map(level, first), strict=True))
        out.update((i, level(i)) for i in even if i not in out)
    rest = [i for i in order if i not in out]
    # Q_R blocks are kept (on the workers) only while a later box may start from them
    done = [(widths[i], lv.q_r) for i, (lv, _) in out.items() if lv.q_r is not None and rest]
    out = {i: (dataclasses.replace(lv, q_r=None), st) for i, (lv, st) in out.items()}
    for i in rest:  # each its own fixed point from the best warm start
        inside = [(w, q) for w, q in done if all(a <= b for a, b in
                                                 zip(w, widths[i], strict=True))]
        lv, st = level(i, max(inside, key=lambda wq: sum(wq[0]))[1] if inside else None)
        if lv.q_r is not None:
            done = [(w, q) for w, q in done if not all(  # keep only what may still warm
                a <= b for a, b in zip(w, widths[i], strict=True))] + [(widths[i], lv.q_r)]
        out[i] = dataclasses.replace(lv, q_r=None), st
    return [out[i] for i in range(len(boxes))]


def _mode_sets(spec: RunSpec, source: SetSource, mode: Mode, boxes: list[tuple[float, ...]],
               even: bool, bar: Progress
               ) -> tuple[Margin | None, str | None, list[tuple[RobustLevel, Status]],
                          list[Status]]:
    """One mode: its margin (if the threshold or an even box needs it) and its levels."""
    m = url = None
    statuses = []
    if spec.robust.threshold or even:  # the margin: every even box in one pass each
        stage = MarginStage(source, mode, spec.blocks.pairs)
        m, status = ensure(stage, spec.stores)
        url = stage_ref(stage, spec.stores).url
        statuses.append(status)
    bar.update(1)
    done = robust_levels(spec.stores, source, mode, boxes,
                         None if m is None else m.margin)
    bar.update(len(boxes))
    return m, url, done, statuses


def robust_sets(spec: RunSpec, source: SetSource) -> RobustResults:
    """All configured noise levels and modes, and the thresholds. The modes run at once (in
    threads of this process: their tasks share the workers, and the driver only waits)."""
    t0 = time.perf_counter()
    grid = source.blocks.grid
    rows, by_level = [], {}
    n_q, n_s = source.viable.counts["Q"], source.viable.counts["S"]
    boxes = [(eta,) for eta in spec.robust.eta] + [tuple(b) for b in spec.robust.boxes]
    spacing = tuple(a.spacing for a in grid.action_axes)
    even = any(len(set(half_widths(b, spacing))) == 1 for b in boxes)
    levels, thresholds, statuses, margin_stores = [], {}, [], {}
    modes = list(spec.robust.modes)
    if boxes or spec.robust.threshold:
        _ = source.q_v  # the blocks' corners and Q_V made once, before the threads
    bar = Progress(len(modes) * (len(boxes) + 1), "robust sets", spec.context.progress,
                   "store")
    with bar, thread_pool(len(modes)) as pool:
        per_mode = list(pool.map(lambda mode: _mode_sets(spec, source, mode, boxes, even,
                                                         bar), modes))
    for mode, (m, url, done, mode_statuses) in zip(modes, per_mode, strict=True):
        if m is not None:
            thresholds[mode], margin_stores[mode] = m.threshold, url
        statuses += mode_statuses + [st for _, st in done]
        levels += [lv for lv, _ in done]
    if not spec.robust.threshold:
        thresholds = {}
    for lv in levels:
        q, s = lv.q_r_count, int(lv.s_r.sum())
        row = {"mode": lv.mode, "Q_R": q, "S_R": s, "Q_R/Q": q / n_q, "S_R/S": s / n_s,
               "store": lv.ref.url}
        if len(lv.eta) == 1:  # a single action: the level as configured, in the axis' unit
            by_level[(lv.mode, lv.eta[0])] = lv
            row.update({"eta": lv.eta[0], "half_width": lv.half_widths[0],
                        "eta_applied": lv.half_widths[0] * grid.action_axes[0].spacing,
                        "unit": grid.action_axes[0].unit})
        else:
            by_level[(lv.mode, lv.eta)] = lv
            row.update({"eta": list(lv.eta), "eta_units": [a.unit for a in grid.action_axes],
                        "half_widths": list(lv.half_widths)})
        rows.append(row)
    reused = sum(st.action == "reused" for st in statuses)
    action = "reused" if statuses and reused == len(statuses) else "computed"
    why = (f"{reused} of {len(statuses)} stores reused" if statuses
           else "no noise levels configured")
    return RobustResults(rows, thresholds, by_level, Status.since(t0, action, why),
                         margin_stores)
