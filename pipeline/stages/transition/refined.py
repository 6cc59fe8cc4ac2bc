"""The refined transition store (``transition.refine: k``): the edge refinement of
:mod:`pipeline.stages.transition.refine` as chunk tasks on Dask, into an ordinary transition store.

Each chunk of the store is a whole number of coarse blocks per axis. One task per chunk
(``refine_chunk``) refines it (:func:`pipeline.stages.transition.refine.refine_region`, on the chunk
and the first line of the next one: its blocks' far edges, which both chunks simulate),
writes its own region, then its flag in ``_progress/chunk_complete``; a killed run redoes
only the unflagged chunks. Every chunk's result depends on the model alone, so the store is
content-keyed like a dense one and downstream stages read it the same way.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.algorithms.grid import Grid, chunk_indices, chunk_region
from pipeline.config import model_registry
from pipeline.figures import labels
from pipeline.stages.transition.algorithm import step_checked
from pipeline.stages.transition.layout import FLOAT_CODEC, INT8_CODEC, TransitionJob
from pipeline.stages.transition.refine import VERSION as REFINE_VERSION
from pipeline.stages.transition.refine import RefineSettings, refine_region
from pipeline.stores import cache, chunked
from pipeline.stores.cache import ArraySpec

log = logging.getLogger(__name__)

#: a refined store's chunks hold ~16x the dense chunk's points (512 x 512 in 2-D): a chunk
#: simulates a few percent of its points, so its fixed costs (five array writes, its flag,
#: its task) would dominate at 4x (NSLIP 4000^2: transition 9.5 -> 6.9 s), and fewer lines
#: at chunk edges are simulated twice
CHUNK_SCALE = 16


def refined_chunk(grid: Grid, target_points: int, k: int) -> tuple[int, ...]:
    """Chunks of ~``CHUNK_SCALE`` x ``target_points`` points, each edge a multiple of k (or
    the whole axis), so coarse blocks never straddle two chunks."""
    chunk = grid.chunk_shape(CHUNK_SCALE * target_points)
    return tuple(min(n, math.ceil(c / k) * k) for c, n in zip(chunk, grid.shape, strict=True))


STATS = "_progress/refine_stats"  #: per chunk: its refinement's counts (STAT_FIELDS)


def stat_fields(k: int) -> list[str]:
    """The counts a chunk's refinement keeps: simulations per phase (the lattice, each
    level of halving, the outcome's edges traced and the ok points filled beside them, the
    cells crossed), then its levels and its final blocks."""
    return ["lattice", *[f"level {i}" for i in range(1, k.bit_length() + 1)], "trace",
            "trace ok", "cell", "levels", "final_blocks"]


def stat_row(stats: dict[str, Any], fields: list[str]) -> np.ndarray:
    phases = stats["simulated_by_phase"]
    unknown = set(phases) - set(fields)
    if unknown:
        raise ValueError(f"refinement phases {sorted(unknown)} not among {fields}")
    return np.array([phases.get(f, 0) for f in fields[:-2]]
                    + [stats["levels"], stats["final_blocks"]], dtype=np.int64)


def refined_arrays(grid: Grid, chunk: tuple[int, ...], state_dim: str,
                   names: list[str], k: int) -> dict[str, ArraySpec]:
    """The arrays a refined store has beyond a dense one."""
    units = [a.si_unit for a in grid.state_axes]
    blocks = tuple(math.ceil(n / c) for n, c in zip(grid.shape, chunk, strict=True))
    fields = stat_fields(k)
    return {
        STATS: ArraySpec([*(f"chunk_{n}" for n in names), "refine_stat"], (*blocks, len(fields)),
                         "int64", (*(1,) * len(blocks), len(fields)), fill_value=-1,
                         attrs={
            "long_name": "refinement counts of each chunk", "units": labels.DIMENSIONLESS,
            "fields": fields}),
        "simulated": ArraySpec(names, grid.shape, "int8", chunk, fill_value=0,
                               compressors=INT8_CODEC, attrs={
            "long_name": "simulated (1) or filled (0)", "units": labels.DIMENSIONLESS,
            "description": "1: the model was simulated at this point; 0: filled by the edge "
                           "refinement (the block's outcome and an interpolated successor)",
            "flag_values": [0, 1], "flag_meanings": "filled simulated"}),
        "fill_error": ArraySpec([*names, state_dim], (*grid.shape, grid.n_state), "float32",
                                (*chunk, grid.n_state), fill_value=0.0,
                                compressors=FLOAT_CODEC, attrs={
            "long_name": "bound on the interpolated successor's error",
            "units_per_component": units, "units": labels.joint_units(units),
            "description": "e per state axis at a filled point whose step is ok (the true "
                           "successor lies within +-e of the interpolated one, an interval "
                           "inside one cell of the state grid); 0 at simulated points"})}


class _Simulator:
    """The model at points of one box of the grid (local flat indices), recording the
    diagnostics of what it simulates."""

    def __init__(self, job: TransitionJob, box: tuple[slice, ...]) -> None:
        self.model = model_registry.load(job.model, job.module)
        self.job, self.box = job, box
        self.shape = tuple(r.stop - r.start for r in box)
        self.diags = {k: np.full(self.shape, np.nan) for k in job.diagnostics}

    def __call__(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        index = np.unravel_index(flat, self.shape)
        points = np.stack([a.si_values()[r.start + i] for a, r, i in
                           zip(self.job.grid.axes, self.box, index, strict=True)], axis=1)
        next_state, outcome, diags = step_checked(self.model, self.job.params, points,
                                                  self.job.tol)
        for k, v in diags.items():
            self.diags[k].ravel()[flat] = v
        return next_state, outcome


def refine_chunk(index: tuple[int, ...], job: TransitionJob) -> dict[str, Any]:
    """Stage 1 on chunk ``index`` (on a worker): refine and fill it, write its region, then
    its flag; returns the counts."""
    grid = job.grid
    region = chunk_region(index, grid.shape, job.chunk)
    # the chunk and the first line of the next one: the far edges of its blocks
    box = tuple(slice(r.start, min(r.stop + 1, n)) for r, n in zip(region, grid.shape,
                                                                    strict=True))
    simulate = _Simulator(job, box)
    values = [a.si_values() for a in grid.state_axes]
    refined = refine_region(simulate.shape, values, simulate, job.fill.settings)
    own = tuple(slice(0, r.stop - r.start) for r in region)
    group = cache.open_group(job.url, mode="r+")
    group["next_state"][region] = refined.next_state[own]
    group["outcome"][region] = refined.outcome[own]
    group["fill_error"][region] = refined.fill_error[own]
    for k, v in simulate.diags.items():
        group[f"diag_{k}"][region] = v[own]
    group["simulated"][region] = refined.simulated[own].astype(np.int8)
    group[STATS][index] = stat_row(refined.stats, stat_fields(job.fill.settings.k))
    chunked.seal(job.url, index)  # after the data: a killed task leaves no flag
    return refined.stats


@dataclass(frozen=True)
class RefinedFill:
    """The edge refinement as a transition store's filling strategy: chunks of whole coarse
    blocks, each refined and filled by one task (:func:`refine_chunk`), the ``simulated`` and
    ``fill_error`` arrays beside the map, and the ``refinement`` attribute of the run."""

    settings: RefineSettings

    def content(self) -> dict[str, Any] | None:
        return {"refine": {**dataclasses.asdict(self.settings), "version": REFINE_VERSION}}

    def chunk_shape(self, grid: Grid, target_points: int) -> tuple[int, ...]:
        return refined_chunk(grid, target_points, self.settings.k)

    def arrays(self, grid: Grid, chunk: tuple[int, ...]) -> dict[str, ArraySpec]:
        return refined_arrays(grid, chunk, labels.STATE_DIM, list(grid.names),
                              self.settings.k)

    @property
    def task(self) -> Callable[[tuple[int, ...], TransitionJob], Any]:
        return refine_chunk

    def finish(self, job: TransitionJob, results: list[dict[str, Any]], chunks: int,
               seconds: float) -> None:
        """The store's ``refinement`` attribute: what was simulated, by phase, over every
        chunk (those of earlier runs of a resumed or repaired store too)."""
        points = math.prod(job.grid.shape)
        group = cache.open_group(job.url)
        flags = group["simulated"]  # chunk by chunk: bounded memory
        simulated = int(sum(np.count_nonzero(flags.blocks[i])
                            for i in chunk_indices(job.grid.shape, job.chunk)))
        fields = list(group[STATS].attrs["fields"])
        rows = group[STATS][...].reshape(-1, len(fields))
        if (rows < 0).any():
            raise RuntimeError(f"{job.url}: a chunk's refinement counts are missing")
        total = dict(zip(fields, rows.sum(axis=0).tolist(), strict=True))
        counts = {f: total[f] for f in fields[:-2] if total[f]}
        stats = {"points": points, "simulated": simulated,
                 "fraction_simulated": simulated / points,
                 # simulations per phase, the lines two chunks share counted twice
                 "simulated_by_phase": counts, "chunks_refined": len(rows),
                 "chunks_refined_by_this_run": len(results),
                 "chunks": chunks, "levels": int(rows[:, -2].max(initial=0)),
                 "final_blocks": total["final_blocks"],
                 "seconds": round(seconds, 3)}
        cache.open_group(job.url, mode="r+").attrs["refinement"] = stats
        log.info("transition store %s: refined, %.2f %% of %d points simulated", job.url,
                 100 * stats["fraction_simulated"], points)
