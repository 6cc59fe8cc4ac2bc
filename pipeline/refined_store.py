"""The refined transition store (``transition.refine: k``): the edge refinement of
:mod:`pipeline.stages.refine` run against Dask workers, resumable, into an ordinary
transition store.

Execute: the driver runs the refinement; every batch of points it asks for is split into
parts, one Dask task each, which simulate their points and write them as one part of the
store's ``_progress/parts`` group (indices, next states, outcomes, diagnostics), then return
them. A killed run resumes from the parts written: every decision of the refinement depends
only on simulated values, so the rerun asks for the same points and finds them there. Once
the map is certified, the driver writes every chunk of the map (simulated and filled points,
the ``simulated`` flags, the bounds ``fill_error``) and its flag in ``_progress/chunk_complete``,
then marks the store complete. Downstream stages read it like a dense store.
"""

from __future__ import annotations

import hashlib
import logging
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline import cache, model_registry
from pipeline.cache import ArraySpec
from pipeline.stages.certify import Certifier
from pipeline.stages.grid import Grid, chunk_indices, chunk_region
from pipeline.stages.refine import RefinedMap, refine_map

if TYPE_CHECKING:
    from distributed import Client

    from pipeline.transition_store import TransitionPlan

log = logging.getLogger(__name__)

PARTS = "_progress/parts"  #: one subgroup per simulated part
PART_POINTS = 1 << 15  #: points per simulation task at most


@dataclass(frozen=True)
class PartJob:
    """What a worker needs to simulate one part (frozen, pickled)."""

    model: str
    module: str | None
    params: Any
    grid: Grid
    tol: float
    url: str


def grid_points(grid: Grid, flat: np.ndarray) -> np.ndarray:
    """SI coordinates (m, D) of the grid points with flat indices ``flat`` (the same floats
    as :meth:`Grid.points`)."""
    index = np.unravel_index(flat, grid.shape)
    return np.stack([a.si_values()[i] for a, i in zip(grid.axes, index, strict=True)], axis=1)


def simulate_part(flat: np.ndarray, name: str, job: PartJob
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Simulate the grid points ``flat`` and write them as part ``name`` (on a worker)."""
    model = model_registry.load(job.model, job.module)
    points = grid_points(job.grid, flat)
    if model.step_diagnostics is not None:
        next_state, outcome, diags = model.step_diagnostics(job.params, points, job.tol)
    else:
        (next_state, outcome), diags = model.step(job.params, points, job.tol), {}
    group = cache.open_group(job.url, mode="r+", consolidated=False).require_group(
        f"{PARTS}/{name}")
    arrays = {"index": np.asarray(flat, dtype=np.int64), "next_state": next_state,
              "outcome": outcome, **{f"diag_{k}": v for k, v in diags.items()}}
    for key, values in arrays.items():
        group.create_array(key, shape=values.shape, dtype=values.dtype, chunks=values.shape,
                           compressors=cache.DERIVED_CODECS, overwrite=True)[...] = values
    # last: a part without it is a killed task's; the digest catches a lost chunk file,
    # which zarr would read back as fill values
    group.attrs["digest"] = _digest(arrays)
    return next_state, outcome


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        h.update(key.encode())
        h.update(np.ascontiguousarray(arrays[key]).tobytes())
    return h.hexdigest()


def read_parts(url: str, grid: Grid, diagnostics: list[str]
               ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], dict[str, np.ndarray]]:
    """(next_state, outcome, simulated) and the diagnostics of every complete, undamaged
    part of the store (a damaged or unfinished part is removed: its points are redone)."""
    d = grid.n_state
    next_state = np.full((*grid.shape, d), np.nan)
    outcome = np.full(grid.shape, -1, dtype=np.int8)
    simulated = np.zeros(grid.shape, dtype=bool)
    diags = {k: np.full(grid.shape, np.nan) for k in diagnostics}
    group = cache.open_group(url, mode="r+", consolidated=False)  # the parts stored now
    if PARTS not in group:
        return (next_state, outcome, simulated), diags
    parts = group[PARTS]
    for name, part in list(parts.groups()):
        try:
            values = {k: part[k][...] for k in ("index", "next_state", "outcome",
                                               *(f"diag_{n}" for n in diagnostics))}
            if part.attrs.get("digest") != _digest(values):
                raise ValueError("unfinished or damaged (digest)")
            flat = values["index"]
        except Exception as exc:  # whatever the codec raises, the part is unusable
            log.warning("transition store %s: part %s unusable (%s); redoing its points", url,
                        name, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
            del parts[name]
            continue
        next_state.reshape(-1, d)[flat] = values["next_state"]
        outcome.ravel()[flat] = values["outcome"]
        simulated.ravel()[flat] = True
        for k in diagnostics:
            diags[k].ravel()[flat] = values[f"diag_{k}"]
    return (next_state, outcome, simulated), diags


def refined_arrays(grid: Grid, chunk: tuple[int, ...], state_dim: str,
                   names: list[str]) -> dict[str, ArraySpec]:
    """The two arrays a refined store has beyond a dense one."""
    from pipeline import labels
    from pipeline.transition_store import FLOAT_CODEC, INT8_CODEC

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
            "units_per_component": [a.si_unit for a in grid.state_axes],
            "units": labels.joint_units([a.si_unit for a in grid.state_axes]),
            "description": "e per state axis at a filled point whose step is ok (the true "
                           "successor lies within +-e of the interpolated one, which is "
                           "snapped onto a grid node where that interval crosses one); 0 at "
                           "simulated points"})}


def run_refined(plan: TransitionPlan, client: Client) -> RefinedMap:
    """Refine the plan's map on ``client``, write every chunk still unflagged, mark it done."""
    from distributed import wait

    job = plan.job
    assert job.refine is not None
    grid = job.grid
    diagnostics = sorted(job.diagnostics)
    t0 = time.perf_counter()
    start, diags = read_parts(job.url, grid, diagnostics)
    resumed = int(start[2].sum())
    part_job = PartJob(job.model, job.module, job.params, grid, job.tol, job.url)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    batches: list[int] = []

    def simulate(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        size = max(1024, min(PART_POINTS, -(-len(flat) // (4 * n_workers))))
        pieces = [flat[i:i + size] for i in range(0, len(flat), size)]
        names = [uuid.uuid4().hex for _ in pieces]
        futures = client.map(simulate_part, pieces, names, job=part_job, pure=False)
        wait(futures)
        results = client.gather(futures)
        batches.append(len(flat))
        return (np.concatenate([r[0] for r in results]),
                np.concatenate([r[1] for r in results]))

    values = [a.si_values() for a in grid.state_axes]
    refined = refine_map(grid.shape, values, simulate, Certifier(values, job.boxes),
                         job.refine, start=start)
    if diagnostics:  # the points simulated by this run: their diagnostics from the parts
        _, diags = read_parts(job.url, grid, diagnostics)
    t_refine = time.perf_counter() - t0
    write_map(job.url, grid, job.chunk, refined, diags, plan.todo)
    stats = {**refined.stats, "resumed_points": resumed, "batches": len(batches),
             "refine_seconds": round(t_refine, 3),
             "write_seconds": round(time.perf_counter() - t0 - t_refine, 3)}
    cache.open_group(job.url, mode="r+").attrs["refinement"] = stats
    log.info("transition store %s: refined, %.2f %% of %d points simulated (%d resumed), "
             "%d certification rounds", job.url, 100 * stats["fraction_simulated"],
             stats["points"], resumed, stats["certification_rounds"])
    return refined


def write_map(url: str, grid: Grid, chunk: tuple[int, ...], refined: RefinedMap,
              diags: dict[str, np.ndarray], todo: tuple[tuple[int, ...], ...]) -> None:
    """Write the chunks ``todo`` of the refined map, each followed by its flag."""
    from pipeline.transition_store import PROGRESS

    group = cache.open_group(url, mode="r+")
    arrays = {"next_state": refined.next_state, "outcome": refined.outcome,
              "simulated": refined.simulated.astype(np.int8), "fill_error": refined.fill_error,
              **{f"diag_{k}": v for k, v in diags.items()}}
    handles = {name: group[name] for name in arrays}
    flags = group[PROGRESS]
    todo_set = set(todo)

    def one(index: tuple[int, ...]) -> None:
        region = chunk_region(index, grid.shape, chunk)
        for name, values in arrays.items():
            handles[name][region] = values[region]
        flags[index] = 1  # after the data: a killed write leaves the chunk to redo

    with ThreadPoolExecutor(4) as pool:  # the codecs release the GIL
        list(pool.map(one, [i for i in chunk_indices(grid.shape, chunk) if i in todo_set]))
