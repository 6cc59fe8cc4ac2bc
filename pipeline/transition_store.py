"""The transition store: plan the chunks, fan them out on Dask, resume what is missing.

Plan, then execute: the driver creates the store's template (arrays, coordinates, a
``chunk_complete`` flag per chunk), lists the chunks whose flag is unset, and maps
:func:`write_chunk` over them; each task simulates its chunk and writes exactly its own
region, then its flag. The store is marked complete when every flag is set.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from distributed import Client, as_completed
from tqdm import tqdm
from zarr.codecs import BloscCodec, BloscShuffle, ZstdCodec

from models.base import OUTCOME_NAMES
from pipeline import cache
from pipeline.cache import StoreRef
from pipeline.config import RunSpec
from pipeline.grid import Grid, chunk_grid, chunk_indices, chunk_region
from pipeline.stages.transition import simulate_chunk

log = logging.getLogger(__name__)

STAGE = "transition"
VERSION = "1"  # bump when the meaning of the stored map changes

FLOAT_CODEC = ZstdCodec(level=3)
INT8_CODEC = BloscCodec(cname="zstd", clevel=5, shuffle=BloscShuffle.bitshuffle, typesize=1)


@dataclass(frozen=True)
class TransitionJob:
    """What a worker needs to fill one chunk (frozen, pickled to the workers)."""

    model: str
    params: Any
    grid: Grid
    tol: float
    url: str
    chunk: tuple[int, ...]


def transition_content(spec: RunSpec) -> dict[str, Any]:
    """Exactly what determines the transition map's content."""
    return {"model": spec.model, "params": spec.params,
            "axes": [{"name": a.name, "lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit}
                     for a in spec.axes],
            "tol": spec.transition.tol}


def transition_ref(spec: RunSpec) -> StoreRef:
    key = cache.store_key(STAGE, VERSION, transition_content(spec))
    return cache.store_ref(spec.store_root, STAGE, spec.model, key)


def write_chunk(index: tuple[int, ...], job: TransitionJob) -> tuple[int, ...]:
    """Simulate chunk ``index`` and write its region, then its completion flag (on a worker)."""
    import importlib

    model = importlib.import_module(f"models.{job.model}")
    region = chunk_region(index, job.grid.shape, job.chunk)
    next_state, outcome = simulate_chunk(model, job.params, job.grid, region, job.tol)
    group = cache.open_group(job.url, mode="r+")
    group["next_state"][region] = next_state
    group["outcome"][region] = outcome
    group["chunk_complete"][index] = 1  # after the data: a killed task leaves no flag
    return index


def _create(ref: StoreRef, grid: Grid, chunk: tuple[int, ...], attrs: dict[str, Any]) -> None:
    group = cache.create_group(ref, {**attrs, "chunk": list(chunk)})
    names = list(grid.names)
    for axis in grid.axes:
        coord = group.create_array(axis.name, shape=(axis.n,), dtype="float64",
                                   chunks=(axis.n,), dimension_names=[axis.name],
                                   compressors=FLOAT_CODEC)
        coord[:] = axis.si_values()
        coord.attrs.update({"units": axis.si_unit, "role": axis.role,
                            "config_unit": axis.unit, "config_lo": axis.lo, "config_hi": axis.hi})
    ns = group.create_array("next_state", shape=(*grid.shape, grid.n_state), dtype="float64",
                            chunks=(*chunk, grid.n_state), fill_value=np.nan,
                            dimension_names=[*names, "state_dim"], compressors=FLOAT_CODEC)
    ns.attrs.update({"description": "state at the next apex (NaN unless outcome == 0)",
                     "state_names": [a.name for a in grid.state_axes],
                     "units": [a.si_unit for a in grid.state_axes]})
    oc = group.create_array("outcome", shape=grid.shape, dtype="int8", chunks=chunk,
                            fill_value=-1, dimension_names=names, compressors=INT8_CODEC)
    oc.attrs["codes"] = {str(k): v for k, v in OUTCOME_NAMES.items()}
    blocks = chunk_grid(grid.shape, chunk)
    group.create_array("chunk_complete", shape=blocks, dtype="int8", chunks=(1,) * len(blocks),
                       fill_value=0, dimension_names=[f"chunk_{n}" for n in names],
                       compressors=INT8_CODEC)


def ensure_transition_store(spec: RunSpec, client: Client | None, config: dict[str, Any],
                            progress: bool) -> tuple[StoreRef, dict[str, Any]]:
    """Reuse, resume or compute the transition store; returns it and what happened."""
    ref = transition_ref(spec)
    grid = Grid(spec.axes)
    chunk = grid.chunk_shape(spec.transition.chunk_points)
    t0 = time.perf_counter()
    attrs = cache.read_attrs(ref.url)
    if attrs.get("complete") and not spec.force:
        return ref, _status("reused", "complete store with this key", t0, 0, 0)
    if spec.force:
        why = "force=true"
    elif not attrs:
        why = "no store with this key"
    elif attrs.get("key") != ref.key or tuple(attrs.get("chunk", ())) != chunk:
        why = "incomplete store with other chunking; starting over"
    else:
        why = None
    if why is not None:
        _create(ref, grid, chunk, {"model": spec.model,
                                   "content": transition_content(spec), "config": config})
    group = cache.open_group(ref.url)
    done = group["chunk_complete"][...]
    todo = [i for i in chunk_indices(grid.shape, chunk) if not done[i]]
    total = int(done.size)
    if why is None:
        why = f"resumed an incomplete store: {len(todo)} of {total} chunks missing"
    if client is None:
        raise RuntimeError("the transition store needs computing but no Dask client was given")
    job = TransitionJob(spec.model, spec.params, grid, spec.transition.tol, ref.url, chunk)
    futures = client.map(write_chunk, todo, job=job, pure=False)
    bar = tqdm(total=total, initial=total - len(todo), unit="chunk", disable=not progress,
               desc=f"{STAGE} {spec.model}", file=sys.stderr)
    for future in as_completed(futures):
        future.result()  # re-raise a worker's error here
        bar.update(1)
    bar.close()
    if not cache.open_group(ref.url)["chunk_complete"][...].all():
        raise RuntimeError(f"{ref.url}: chunks missing after the fan-out")
    cache.mark_complete(ref.url)
    return ref, _status("computed", why, t0, len(todo), total)


def _status(action: str, why: str, t0: float, computed: int, total: int) -> dict[str, Any]:
    return {"action": action, "why": why, "seconds": time.perf_counter() - t0,
            "chunks_computed": computed, "chunks_total": total}


def show_progress(setting: bool | None) -> bool:
    """A bar when asked, or by default when stderr is a terminal and not under CI."""
    if setting is not None:
        return setting
    return sys.stderr.isatty() and not os.environ.get("CI")
