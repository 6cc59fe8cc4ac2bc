"""The viable-sets store: Q_V, S_V (and Q_N, S_N) computed from a complete transition store.

Computed block by block (:class:`~pipeline.execution.map_blocks.MapBlocks`): the grid-sized
sets Q_N and Q_V are written by the blocks into their own rows; the state sets, the number of viable
actions per state and the counts the report needs are small and kept in the driver, so a
later run reads them without touching the grid-sized arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import zarr

from pipeline.algorithms.blocks import total
from pipeline.execution.map_blocks import MapBlocks
from pipeline.figures import labels
from pipeline.stages.viable.algorithm import viable_blocks
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs, StoreContext, inputs_ref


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
    #: Q_V as the map's blocks when computed by this run (None when read back)
    q_v: list[Any] | None = field(default=None, repr=False, compare=False)

    @property
    def hypervolume(self) -> float:
        """|Q_V| / |Q|, the fitness of the PSO (paper Sec. V-C)."""
        return self.counts["Q_V"] / self.counts["Q"]


def viable_inputs(transition: StoreRef, lookup: str = "conservative") -> Inputs:
    """What the viable sets read: the transition map, and the lookup rule where it is not
    the conservative one (whose stores keep their keys)."""
    return Inputs({"transition": transition},
                  {} if lookup == "conservative" else {"lookup": lookup})


def viable_ref(at: StoreContext, transition: StoreRef, lookup: str = "conservative"
               ) -> StoreRef:
    """The viable store of the transition map in ``transition``."""
    return inputs_ref(ViableStage.name, ViableStage.version, viable_inputs(transition, lookup),
                      at)


@dataclass(frozen=True, eq=False)
class ViableStage:
    """Q_V = the greatest fixed point of Q_V = {(s, a) in Q_N : s' in S_V}, S_V = proj(Q_V)."""

    blocks: MapBlocks  #: the complete transition map, as row blocks

    name: ClassVar[str] = "viable"
    #: 2: crc32c checksums on every chunk; 3: blocked, counts in the attributes; 4: labelled
    #: for a plain xr.open_zarr (units and long_name on every array, <angle>_deg coordinates)
    version: ClassVar[str] = "4"

    def inputs(self) -> Inputs:
        return viable_inputs(self.blocks.ref, self.blocks.lookup)

    def compute(self, ref: StoreRef) -> ViableResult:
        b, grid = self.blocks, self.blocks.grid
        q_v, s_n, s_v, iterations = viable_blocks(b.ex, b.rows, b.corners, b.q_n, grid.n_state)
        outcomes = b.outcome_counts
        counts = {"Q": int(np.prod(grid.shape)),
                  "Q_feas": int(sum(n for c, n in outcomes.items() if c != 1)),
                  "Q_N": total(b.ex, b.q_n), "Q_V": total(b.ex, q_v), "S": int(s_v.size),
                  "S_N": int(s_n.sum()), "S_V": int(s_v.sum())}
        return ViableResult(ref, s_n, s_v, b.action_counts(q_v), counts, outcomes, iterations,
                            q_v)

    def layout(self, r: ViableResult) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        grid = self.blocks.grid
        dims, sdims = list(grid.names), [a.name for a in grid.state_axes]
        arrays = {name: a for name, (a, _) in labels.axis_coordinates(grid.axes).items()}
        for name, description in (("Q_N", "Q_N: non-failing state-action pairs"),
                                  ("Q_V", "Q_V: viable state-action pairs")):
            arrays[name] = ArraySpec(dims, grid.shape, "bool", self.blocks.chunks(),
                                     {"long_name": description, "units": labels.DIMENSIONLESS})
        for name, (values, description) in _small(r).items():
            arrays[name] = ArraySpec(sdims, values.shape, values.dtype, attrs={
                "long_name": description, "units": labels.DIMENSIONLESS})
        attrs = {"iterations": r.iterations,
                 "counts": r.counts,
                 "outcome_counts": {str(k): v for k, v in r.outcome_counts.items()}}
        return arrays, attrs

    def write(self, group: zarr.Group, ref: StoreRef, r: ViableResult) -> None:
        for name, (_, values) in labels.axis_coordinates(self.blocks.grid.axes).items():
            group[name][...] = values
        for name, (values, _) in _small(r).items():
            group[name][...] = values
        self.blocks.write(self.blocks.q_n, ref.url, "Q_N")
        self.blocks.write(r.q_v, ref.url, "Q_V")

    def read(self, ref: StoreRef) -> ViableResult:
        return read_viable(ref)


def _small(r: ViableResult) -> dict[str, tuple[np.ndarray, str]]:
    """The state-sized arrays of the store: values and description."""
    return {"S_N": (r.s_n, "S_N = proj(Q_N): states with a non-failing action"),
            "S_V": (r.s_v, "S_V = proj(Q_V): viability kernel"),
            "viable_actions": (r.viable_actions, "number of actions a with (s, a) in Q_V")}


def read_viable(ref: StoreRef) -> ViableResult:
    """The state sets and counts of a complete viable store (no grid-sized array is read)."""
    g = cache.open_group(ref.url)
    a = g.attrs
    return ViableResult(ref, g["S_N"][...], g["S_V"][...], g["viable_actions"][...],
                        dict(a["counts"]), {int(k): v for k, v in a["outcome_counts"].items()},
                        int(a["iterations"]))
