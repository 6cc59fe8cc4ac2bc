"""The viable-sets store: Q_V, S_V (and Q_N, S_N) computed from a complete transition store."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from pipeline import cache
from pipeline.cache import StoreRef
from pipeline.config import RunSpec
from pipeline.stages.grid import Grid
from pipeline.stages.lookup import successor_corners
from pipeline.stages.viable import ViableSets, viable_sets

STAGE = "viable"
VERSION = "2"  # 2: crc32c checksums on every chunk


def load_transition(ref: StoreRef) -> tuple[np.ndarray, np.ndarray]:
    """outcome and next_state of a complete transition store (refuses an incomplete one)."""
    group = cache.require_complete(ref)
    return group["outcome"][...], group["next_state"][...]


def grid_corners(grid: Grid, next_state: np.ndarray) -> np.ndarray:
    """Successor corners of a transition map on ``grid`` (for every set lookup downstream)."""
    return successor_corners(next_state, [a.si_values() for a in grid.state_axes])


def coordinate_arrays(grid: Grid) -> dict[str, tuple[list[str], Any, dict[str, Any]]]:
    """Coordinate arrays of a store on ``grid`` (SI values, with units)."""
    return {a.name: ([a.name], a.si_values(), {"units": a.si_unit, "role": a.role})
            for a in grid.axes}


def viable_ref(spec: RunSpec, upstream: StoreRef) -> StoreRef:
    """The viable store of the transition map in ``upstream``."""
    key = cache.store_key(STAGE, VERSION, {"transition": upstream.key})
    return cache.store_ref(spec.store_root, STAGE, spec.model, key)


def ensure_viable_store(spec: RunSpec, upstream: StoreRef, outcome: np.ndarray,
                        corners: np.ndarray, config: dict[str, Any]
                        ) -> tuple[StoreRef, ViableSets, dict[str, Any]]:
    """Reuse or compute Q_V / S_V for the transition map in ``upstream`` (its outcome codes
    and successor corners, see :func:`successor_corners`)."""
    t0 = time.perf_counter()
    grid = Grid(spec.axes)
    ref = viable_ref(spec, upstream)
    if cache.is_usable(ref.url) and not spec.force:
        g = cache.open_group(ref.url)
        sets = ViableSets(q_n=g["Q_N"][...], q_v=g["Q_V"][...], s_n=g["S_N"][...],
                          s_v=g["S_V"][...], iterations=int(g.attrs["iterations"]))
        return ref, sets, _status("reused", "complete store with this key", t0)
    why = "force=true" if spec.force else "no complete store with this key"
    sets = viable_sets(outcome, corners, grid.n_state)
    dims = list(grid.names)
    sdims = [a.name for a in grid.state_axes]
    cache.write_arrays(
        ref, coordinate_arrays(grid),
        {"Q_N": (dims, sets.q_n, {"description": "Q_N: non-failing state-action pairs"}),
         "Q_V": (dims, sets.q_v, {"description": "Q_V: viable state-action pairs"}),
         "S_N": (sdims, sets.s_n, {"description": "S_N = proj(Q_N)"}),
         "S_V": (sdims, sets.s_v, {"description": "S_V = proj(Q_V): viability kernel"})},
        {"model": spec.model, "upstream": {"transition": upstream.url}, "iterations":
         sets.iterations, "config": config})
    return ref, sets, _status("computed", why, t0)


def viable_q_v(spec: RunSpec, upstream: StoreRef, config: dict[str, Any]
               ) -> tuple[StoreRef, np.ndarray]:
    """Q_V of the (complete) transition map in ``upstream``: read from a usable viable store
    without loading the map, else computed (and stored) from it."""
    ref = viable_ref(spec, upstream)
    if cache.is_usable(ref.url) and not spec.force:
        return ref, cache.open_group(ref.url)["Q_V"][...]
    outcome, next_state = load_transition(upstream)
    corners = grid_corners(Grid(spec.axes), next_state)
    ref, sets, _ = ensure_viable_store(spec, upstream, outcome, corners, config)
    return ref, sets.q_v


def _status(action: str, why: str, t0: float) -> dict[str, Any]:
    return {"action": action, "why": why, "seconds": time.perf_counter() - t0}
