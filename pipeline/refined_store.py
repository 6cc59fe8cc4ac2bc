"""The refined transition store (``transition.refine: k``): the edge refinement of
:mod:`pipeline.stages.refine` as chunk tasks on Dask, into an ordinary transition store.

Plan, then execute, in two stages over the store's chunks (each a whole number of coarse
blocks per axis):

1. ``refine_chunk``: one task per chunk simulates its lattice lines, refines and fills its
   blocks (:func:`pipeline.stages.refine.refine_region`, on the chunk and the first line of
   the next chunk, its blocks' far edges), writes its own region and then its flag in
   ``_progress/chunk_complete``: a killed run redoes only the unflagged chunks;
2. certification rounds: the driver computes the map's state functions (S_V and the margin K
   of both modes, the S_R of the certified boxes) from the store with the set stages' own
   blocked code (:func:`pipeline.stages.certify.state_functions`); then ``certify_chunk``, one
   task per chunk, simulates its unsure points and rewrites them. Another round only if a
   simulated point changed a lookup of those functions. The driver holds state-sized arrays
   only.

The store is marked complete after the last round; downstream stages read it like a dense
store.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from pipeline import cache, model_registry
from pipeline.cache import ArraySpec
from pipeline.map_blocks import DaskExecutor, read_corners, read_q_n
from pipeline.stages.blocks import LocalExecutor, row_blocks
from pipeline.stages.certify import keeps_fixed_point, state_functions
from pipeline.stages.grid import Grid, chunk_indices, chunk_region
from pipeline.stages.lookup import successor_corners
from pipeline.stages.refine import (
    certificate,
    lookups_equal,
    refine_region,
    stored_ambiguity,
)

if TYPE_CHECKING:
    from distributed import Client

    from pipeline.transition_store import TransitionJob, TransitionPlan

log = logging.getLogger(__name__)

CHUNK_SCALE = 4  #: a refined store's chunks hold ~4x the dense chunk's points (fewer
# duplicated lines at chunk edges; each chunk's work is mostly its lattice lines)


def refined_chunk(grid: Grid, target_points: int, k: int) -> tuple[int, ...]:
    """Chunks of ~``CHUNK_SCALE`` x ``target_points`` points, each edge a multiple of k (or
    the whole axis), so coarse blocks never straddle two chunks."""
    chunk = grid.chunk_shape(CHUNK_SCALE * target_points)
    return tuple(min(n, math.ceil(c / k) * k) for c, n in zip(chunk, grid.shape, strict=True))


def refined_arrays(grid: Grid, chunk: tuple[int, ...], state_dim: str,
                   names: list[str]) -> dict[str, ArraySpec]:
    """The two arrays a refined store has beyond a dense one."""
    from pipeline import labels
    from pipeline.transition_store import FLOAT_CODEC, INT8_CODEC

    units = [a.si_unit for a in grid.state_axes]
    return {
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
                           "successor lies within +-e of the interpolated one, which is "
                           "snapped onto a grid node where that interval crosses one); 0 at "
                           "simulated points"})}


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
        if self.model.step_diagnostics is not None:
            next_state, outcome, diags = self.model.step_diagnostics(self.job.params, points,
                                                                     self.job.tol)
            for k, v in diags.items():
                self.diags[k].ravel()[flat] = v
        else:
            next_state, outcome = self.model.step(self.job.params, points, self.job.tol)
        return next_state, outcome


def refine_chunk(index: tuple[int, ...], job: TransitionJob) -> dict[str, Any]:
    """Stage 1 on chunk ``index`` (on a worker): refine and fill it, write its region, then
    its flag; returns the counts."""
    from pipeline.transition_store import PROGRESS

    grid = job.grid
    region = chunk_region(index, grid.shape, job.chunk)
    # the chunk and the first line of the next one: the far edges of its blocks
    box = tuple(slice(r.start, min(r.stop + 1, n)) for r, n in zip(region, grid.shape,
                                                                    strict=True))
    simulate = _Simulator(job, box)
    values = [a.si_values() for a in grid.state_axes]
    refined = refine_region(simulate.shape, values, simulate, job.refine)
    own = tuple(slice(0, r.stop - r.start) for r in region)
    group = cache.open_group(job.url, mode="r+")
    group["next_state"][region] = refined.next_state[own]
    group["outcome"][region] = refined.outcome[own]
    group["fill_error"][region] = refined.fill_error[own]
    for k, v in simulate.diags.items():
        group[f"diag_{k}"][region] = v[own]
    group["simulated"][region] = refined.simulated[own].astype(np.int8)
    group[PROGRESS][index] = 1  # after the data: a killed task leaves no flag
    return refined.stats


def certify_chunk(index: tuple[int, ...], job: TransitionJob,
                  functions: list[np.ndarray]) -> tuple[int, np.ndarray, int]:
    """Stage 2 on chunk ``index`` (on a worker): simulate its unsure points and rewrite them.
    Returns (unsure points, the states (flat) of those whose exact lookups differ from the
    snapped ones, points of the chunk simulated)."""
    grid = job.grid
    region = chunk_region(index, grid.shape, job.chunk)
    group = cache.open_group(job.url, mode="r+")
    next_state = group["next_state"][region]
    outcome = group["outcome"][region]
    simulated = group["simulated"][region].astype(bool)
    values = [a.si_values() for a in grid.state_axes]
    amb = stored_ambiguity(next_state, outcome, simulated, values)
    unsure = certificate(amb, functions)
    if not unsure.any():
        return 0, np.empty(0, dtype=np.int64), int(simulated.sum())
    flat = amb.index[unsure]
    simulate = _Simulator(job, region)
    exact, codes = simulate(flat)
    d = grid.n_state
    corners = successor_corners(exact, values)
    corners[codes != 0] = len(functions[0]) - 1
    moved = flat[~lookups_equal(corners, amb.common[unsure], functions)]
    where = np.unravel_index(moved, next_state.shape[:-1])
    changed = np.unique(np.ravel_multi_index(
        tuple(r.start + i for r, i in zip(region[:d], where[:d], strict=True)),
        grid.state_shape))
    next_state.reshape(-1, d)[flat] = exact
    outcome.ravel()[flat] = codes
    simulated.ravel()[flat] = True
    error = group["fill_error"][region]
    error.reshape(-1, d)[flat] = 0
    # in this order, so that a kill between any two writes leaves a sound map: an exact
    # successor with its old bound, or with none, before the flag says simulated
    group["next_state"][region] = next_state
    group["fill_error"][region] = error
    group["outcome"][region] = outcome
    for k, v in simulate.diags.items():
        stored = group[f"diag_{k}"][region]
        stored.ravel()[flat] = v.ravel()[flat]
        group[f"diag_{k}"][region] = stored
    group["simulated"][region] = simulated.astype(np.int8)
    return int(unsure.sum()), changed, int(simulated.sum())


def check_rows(rows: slice, job: TransitionJob, functions: list[np.ndarray],
               affected: np.ndarray) -> bool:
    """:func:`pipeline.stages.certify.keeps_fixed_point` on one row block (on a worker)."""
    grid = job.grid
    values = [a.si_values() for a in grid.state_axes]
    per_row = math.prod(grid.state_shape[1:])
    first = rows.start * per_row
    mask = np.zeros((rows.stop - rows.start) * per_row, dtype=bool)
    inside = affected[(affected >= first) & (affected < rows.stop * per_row)]
    mask[inside - first] = True
    if not mask.any():
        return True
    return keeps_fixed_point(read_corners(rows, job.url, values), read_q_n(rows, job.url),
                             functions, mask, first, grid.n_state, job.boxes)


def map_functions(job: TransitionJob, client: Client) -> list[np.ndarray]:
    """The state functions of the store's map as it stands, by the set stages' blocked code
    (row blocks read on the workers; a map of one block in the driver)."""
    grid = job.grid
    rows = row_blocks(grid.shape, job.block_points)
    ex = LocalExecutor() if len(rows) == 1 else DaskExecutor(client)
    values = [a.si_values() for a in grid.state_axes]
    corners = ex.map(read_corners, rows, url=job.url, state_values=values)
    q_n = ex.map(read_q_n, rows, url=job.url)
    return state_functions(ex, rows, corners, q_n, grid.n_state, grid.shape[grid.n_state:],
                           job.boxes, job.block_points)


def run_refined(plan: TransitionPlan, client: Client, progress: bool,
                max_rounds: int = 50) -> dict[str, Any]:
    """Both stages for the plan's store on ``client``; the store's ``refinement`` attribute
    records what was done. The caller marks it complete."""
    from distributed import as_completed

    job = plan.job
    t0 = time.perf_counter()
    counts: dict[str, int] = {}
    blocks = levels = 0
    bar = tqdm(total=plan.total, initial=plan.total - len(plan.todo), unit="chunk",
               desc="transition (refined)", disable=not progress, file=sys.stderr)
    futures = client.map(refine_chunk, list(plan.todo), job=job, pure=False)
    for future in as_completed(futures):
        stats = future.result()
        future.release()
        bar.update(1)
        blocks += stats["final_blocks"]
        levels = max(levels, stats["levels"])
        for phase, n in stats["simulated_by_phase"].items():
            counts[phase] = counts.get(phase, 0) + n
    bar.close()
    t_refine = time.perf_counter() - t0
    everything = chunk_indices(job.grid.shape, job.chunk)
    rounds, certified, checks = 0, 0, 0
    functions = client.scatter(map_functions(job, client), broadcast=True)
    while True:
        rounds += 1
        results = client.gather(client.map(certify_chunk, everything, job=job,
                                           functions=functions, pure=False))
        certified += sum(r[0] for r in results)
        affected = np.unique(np.concatenate([r[1] for r in results]))
        if not len(affected):  # no lookup changed: the sets stand
            break
        checks += 1  # some did: are the sets still a fixed point of the map now?
        rows = row_blocks(job.grid.shape, job.block_points)
        if all(client.gather(client.map(check_rows, rows, job=job, functions=functions,
                                        affected=affected, pure=False))):
            break
        if rounds >= max_rounds:
            raise RuntimeError(f"{job.url}: certification not reached in {max_rounds} rounds")
        functions = client.scatter(map_functions(job, client), broadcast=True)
    simulated = sum(r[2] for r in results)
    points = math.prod(job.grid.shape)
    stats = {"points": points, "simulated": simulated, "fraction_simulated": simulated / points,
             "simulated_by_phase": {**counts, "certification": certified},
             "chunks_refined": len(plan.todo), "chunks": plan.total, "levels": levels,
             "final_blocks": blocks, "certification_rounds": rounds,
             "fixed_point_checks": checks,
             "refine_seconds": round(t_refine, 3),
             "certify_seconds": round(time.perf_counter() - t0 - t_refine, 3)}
    cache.open_group(job.url, mode="r+").attrs["refinement"] = stats
    log.info("transition store %s: refined, %.2f %% of %d points simulated, %d certification "
             "rounds (%d points)", job.url, 100 * stats["fraction_simulated"], points, rounds,
             certified)
    return stats
