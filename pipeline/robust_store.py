"""Robust-set and noise-threshold stores, computed from the viable sets and the transition map.

One store per (viable store, mode, noise box) holding Q_R and S_R; the noise box enters the
key as the half-widths in grid nodes (what determines the content), so two noise levels that
select the same nodes share a store. One attribute-only store per (viable store, mode) holds
the threshold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline import cache
from pipeline.cache import StoreRef
from pipeline.config import RunSpec
from pipeline.stages.grid import Grid
from pipeline.stages.robust import Mode, RobustSets, half_widths, noise_threshold, robust_sets
from pipeline.stages.viable import ViableSets
from pipeline.viable_store import coordinate_arrays

STAGE = "robust"
VERSION = "2"  # 2: crc32c checksums on every chunk
THRESHOLD_STAGE = "threshold"
THRESHOLD_VERSION = "1"


def robust_ref(spec: RunSpec, viable: StoreRef, mode: Mode, eta: tuple[float, ...]) -> StoreRef:
    """The robust store of one mode and noise box (keyed by the noise box's grid nodes)."""
    widths = half_widths(eta, tuple(a.spacing for a in Grid(spec.axes).action_axes))
    key = cache.store_key(STAGE, VERSION, {"viable": viable.key, "mode": mode,
                                           "half_widths": list(widths)})
    return cache.store_ref(spec.store_root, STAGE, spec.model, key)


def ensure_robust_store(spec: RunSpec, viable: StoreRef, sets: ViableSets, corners: np.ndarray,
                        mode: Mode, eta: tuple[float, ...], config: dict[str, Any]
                        ) -> tuple[StoreRef, RobustSets, bool]:
    """Reuse or compute Q_R / S_R for one mode and noise box; returns (ref, sets, reused)."""
    grid = Grid(spec.axes)
    widths = half_widths(eta, tuple(a.spacing for a in grid.action_axes))
    ref = robust_ref(spec, viable, mode, eta)
    if cache.is_usable(ref.url) and not spec.force:
        g = cache.open_group(ref.url)
        return ref, RobustSets(g["Q_R"][...], g["S_R"][...], widths,
                               int(g.attrs["iterations"])), True
    r = robust_sets(sets.q_n, sets.q_v, corners, grid.n_state, widths, mode)
    sdims = [a.name for a in grid.state_axes]
    cache.write_arrays(
        ref, coordinate_arrays(grid),
        {"Q_R": (list(grid.names), r.q_r, {"description": f"Q_R ({mode}): robust pairs"}),
         "S_R": (sdims, r.s_r, {"description": f"S_R = proj(Q_R) ({mode})"})},
        {"model": spec.model, "mode": mode, "half_widths": list(widths),
         "eta": list(eta), "eta_units": [a.unit for a in grid.action_axes],
         "iterations": r.iterations, "upstream": {"viable": viable.url}, "config": config})
    return ref, r, False


def ensure_threshold(spec: RunSpec, viable: StoreRef, sets: ViableSets, corners: np.ndarray,
                     mode: Mode) -> tuple[dict[str, Any], bool]:
    """Noise threshold of ``mode`` in the action axis' unit: last non-empty and first empty."""
    grid = Grid(spec.axes)
    key = cache.store_key(THRESHOLD_STAGE, THRESHOLD_VERSION, {"viable": viable.key,
                                                               "mode": mode})
    ref = cache.store_ref(spec.store_root, THRESHOLD_STAGE, spec.model, key)
    if cache.is_usable(ref.url) and not spec.force:
        return dict(cache.open_group(ref.url).attrs["threshold"]), True
    t = noise_threshold(sets.q_n, sets.q_v, corners, grid.n_state, mode)
    spacing = grid.action_axes[0].spacing  # the same multiple of every axis' spacing
    result = {"last_nonempty": None if t.last_nonempty is None else t.last_nonempty * spacing,
              "first_empty": t.first_empty * spacing, "last_nonempty_nodes": t.last_nonempty,
              "first_empty_nodes": t.first_empty, "spacing": spacing,
              "unit": grid.action_axes[0].unit, "evaluations": t.evaluations,
              # several action axes: the same number of nodes on each, in each axis' unit
              "last_nonempty_per_axis": None if t.last_nonempty is None else {
                  a.name: t.last_nonempty * a.spacing for a in grid.action_axes}}
    cache.write_arrays(ref, {}, {}, {"model": spec.model, "mode": mode, "threshold": result,
                                     "upstream": {"viable": viable.url}})
    return result, False


@dataclass
class RobustResults:
    rows: list[dict[str, Any]]  #: one per (mode, eta): sizes and the store
    thresholds: dict[str, dict[str, Any]]  #: per mode
    sets: dict[tuple[str, float], RobustSets]  #: per (mode, eta)
    status: dict[str, Any]


def robust_stage(spec: RunSpec, viable: StoreRef, sets: ViableSets, corners: np.ndarray,
                 config: dict[str, Any]) -> RobustResults:
    """All configured noise levels and modes, and the thresholds."""
    t0 = time.perf_counter()
    grid = Grid(spec.axes)
    rows, reused, total, by_level = [], 0, 0, {}
    n_q, n_s = sets.q_v.size, sets.s_v.size
    levels = [(eta,) for eta in spec.robust.eta_deg] + [tuple(b) for b in spec.robust.boxes]
    for mode in spec.robust.modes:
        for box in levels:
            ref, r, was_reused = ensure_robust_store(spec, viable, sets, corners, mode, box,
                                                     config)
            reused += was_reused
            total += 1
            q, s = int(r.q_r.sum()), int(r.s_r.sum())
            row = {"mode": mode, "Q_R": q, "S_R": s, "Q_R/Q": q / n_q, "S_R/S": s / n_s,
                   "store": ref.url}
            if len(box) == 1:  # a single (angle) action: levels in degrees, as in the paper
                by_level[(mode, box[0])] = r
                row.update({"eta_deg": box[0], "half_width": r.half_widths[0],
                            "eta_grid_deg": r.half_widths[0] * grid.action_axes[0].spacing})
            else:
                by_level[(mode, box)] = r
                row.update({"eta": list(box), "eta_units": [a.unit for a in grid.action_axes],
                            "half_widths": list(r.half_widths)})
            rows.append(row)
    thresholds = {}
    if spec.robust.threshold:
        for mode in spec.robust.modes:
            thresholds[mode], was_reused = ensure_threshold(spec, viable, sets, corners, mode)
            reused += was_reused
            total += 1
    action = "reused" if total and reused == total else "computed"
    why = (f"{reused} of {total} stores reused" if total else "no noise levels configured")
    return RobustResults(rows, thresholds, by_level,
                         {"action": action, "why": why, "seconds": time.perf_counter() - t0})
