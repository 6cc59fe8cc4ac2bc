"""The viable-sets store: Q_V, S_V (and Q_N, S_N) computed from a complete transition store.

Computed block by block (:class:`pipeline.map_blocks.MapBlocks`): the grid-sized sets Q_N and
Q_V are written by the blocks into their own rows; the state sets, the number of viable
actions per state and the counts the report needs are small and kept in the driver, so a
later run reads them without touching the grid-sized arrays.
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
from pipeline.stages.viable import viable_blocks

STAGE = "viable"
VERSION = "3"  # 2: crc32c checksums on every chunk; 3: blocked, counts in the attributes


@dataclass(frozen=True)
class ViableResult:
    """What the later stages need of a viable store (all state-sized or smaller)."""

    ref: StoreRef
    s_n: np.ndarray  #: S_N = proj(Q_N), bool, state shape
    s_v: np.ndarray  #: S_V = proj(Q_V), the viability kernel, bool, state shape
    viable_actions: np.ndarray  #: per state, the number of actions a with (s, a) in Q_V
    counts: dict[str, int]  #: |Q|, |Q_feas|, |Q_N|, |Q_V|, |S|, |S_N|, |S_V|
    outcome_counts: dict[int, int]  #: points per outcome code
    iterations: int

    @property
    def hypervolume(self) -> float:
        """|Q_V| / |Q|, the fitness of the PSO (SPEC §9)."""
        return self.counts["Q_V"] / self.counts["Q"]


def coordinate_specs(grid: Grid) -> dict[str, tuple[ArraySpec, np.ndarray]]:
    """Coordinate arrays of a store on ``grid`` (SI values, with units)."""
    return {a.name: (ArraySpec([a.name], (a.n,), "float64",
                               attrs={"units": a.si_unit, "role": a.role}), a.si_values())
            for a in grid.axes}


def viable_ref(spec: RunSpec, upstream: StoreRef) -> StoreRef:
    """The viable store of the transition map in ``upstream``."""
    key = cache.store_key(STAGE, VERSION, {"transition": upstream.key})
    return cache.store_ref(spec.store_root, STAGE, spec.model, key)


def read_viable(ref: StoreRef) -> ViableResult:
    """The state sets and counts of a complete viable store (no grid-sized array is read)."""
    g = cache.open_group(ref.url)
    a = g.attrs
    return ViableResult(ref, g["S_N"][...], g["S_V"][...], g["viable_actions"][...],
                        dict(a["counts"]), {int(k): v for k, v in a["outcome_counts"].items()},
                        int(a["iterations"]))


def ensure_viable_store(spec: RunSpec, blocks: MapBlocks, config: dict[str, Any]
                        ) -> tuple[ViableResult, list[Any] | None, dict[str, Any]]:
    """Reuse or compute Q_V / S_V of the transition map in ``blocks``; returns the result,
    the Q_V blocks when they were computed (None when reused) and the stage status."""
    t0 = time.perf_counter()
    ref = viable_ref(spec, blocks.ref)
    if cache.is_usable(ref.url) and not spec.force:
        return read_viable(ref), None, _status("reused", "complete store with this key", t0)
    why = "force=true" if spec.force else "no complete store with this key"
    grid, ex = Grid(spec.axes), blocks.ex
    q_v, s_n, s_v, iterations = viable_blocks(ex, blocks.rows, blocks.corners, blocks.q_n,
                                                grid.n_state)
    outcomes = blocks.outcome_counts
    counts = {"Q": int(np.prod(grid.shape)),
              "Q_feas": int(sum(n for c, n in outcomes.items() if c != 1)),
              "Q_N": total(ex, blocks.q_n), "Q_V": total(ex, q_v), "S": int(s_v.size),
              "S_N": int(s_n.sum()), "S_V": int(s_v.sum())}
    result = ViableResult(ref, s_n, s_v, blocks.action_counts(q_v), counts, outcomes,
                          iterations)
    write_viable(spec, blocks, result, q_v, config)
    return result, q_v, _status("computed", why, t0)


def write_viable(spec: RunSpec, blocks: MapBlocks, r: ViableResult, q_v: list[Any],
                 config: dict[str, Any]) -> None:
    """The viable store: Q_N and Q_V written by their blocks, the state sets by the driver."""
    grid = Grid(spec.axes)
    dims, sdims = list(grid.names), [a.name for a in grid.state_axes]
    coords = coordinate_specs(grid)
    arrays = {name: a for name, (a, _) in coords.items()}
    for name, description in (("Q_N", "Q_N: non-failing state-action pairs"),
                              ("Q_V", "Q_V: viable state-action pairs")):
        arrays[name] = ArraySpec(dims, grid.shape, "bool", blocks.chunks(),
                                 {"description": description})
    small = {"S_N": (r.s_n, "S_N = proj(Q_N)"), "S_V": (r.s_v, "S_V = proj(Q_V): viability kernel"),
             "viable_actions": (r.viable_actions, "number of actions a with (s, a) in Q_V")}
    for name, (values, description) in small.items():
        arrays[name] = ArraySpec(sdims, values.shape, values.dtype,
                                 attrs={"description": description})
    attrs = {"model": spec.model, "upstream": {"transition": blocks.ref.url},
             "iterations": r.iterations, "counts": r.counts,
             "outcome_counts": {str(k): v for k, v in r.outcome_counts.items()}, "config": config}
    with cache.derived_store(r.ref, arrays, attrs) as group:
        if group is None:
            return
        for name, (_, values) in coords.items():
            group[name][...] = values
        for name, (values, _) in small.items():
            group[name][...] = values
        blocks.write(blocks.q_n, r.ref.url, "Q_N")
        blocks.write(q_v, r.ref.url, "Q_V")


def _status(action: str, why: str, t0: float) -> dict[str, Any]:
    return {"action": action, "why": why, "seconds": time.perf_counter() - t0}
