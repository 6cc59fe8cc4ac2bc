"""The transition stage: the map of every grid point as a chunked store of the stage
contract (:mod:`pipeline.stores.chunked`: plan, resume, fan-out, completion are the engine's).

Its key covers what determines the map (:func:`transition_content`: the model and its kernel
version, the parameters, the grid, the tolerance, and what the filling strategy adds). Each
chunk is filled by the strategy's task (:class:`pipeline.stages.transition.layout.Fill`: the
dense map, or the edge refinement of :mod:`pipeline.stages.transition.refined`), which writes
exactly its own region, then its flag. The flags are bookkeeping, in a subgroup:
``xr.open_zarr`` of the store shows the map only.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from models.base import OK, point_text
from pipeline.algorithms.grid import chunk_region
from pipeline.config.spec import RunSpec
from pipeline.stages.transition.layout import DenseFill, Fill, TransitionJob, dense_arrays
from pipeline.stages.transition.refine import RefineSettings, auto_k
from pipeline.stages.transition.refined import STATS, RefinedFill
from pipeline.stores import cache, chunked
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.chunked import ALL, PROGRESS, Chunk, ChunkedPlan
from pipeline.stores.derived import Inputs

__all__ = ["ALL", "PROGRESS", "TransitionPlan", "TransitionStage", "corrupt_chunks",
           "plan_transition_stores", "transition_ref"]

#: the arrays filled chunk by chunk; those with a trailing component axis (next_state's
#: state components, a refined map's per-component fill error) have it in one chunk
CHUNKED = ("next_state", "outcome", "simulated", "fill_error", STATS)
COMPONENTS = ("next_state", "fill_error", STATS)  #: one chunk along a last axis

TransitionPlan = ChunkedPlan  #: a transition store's plan (the engine's)


def refine_k(spec: RunSpec) -> int:
    """The refinement's k of ``spec``'s map (0: dense): ``transition.refine``, or when null
    the automatic choice for its grid (:func:`pipeline.stages.transition.refine.auto_k`)."""
    k = spec.transition.refine
    if k is None:  # the refinement keeps the conservative lookup's sets, not the nearest's
        return 0 if spec.lookup == "nearest" else auto_k(spec.grid.shape)
    return k


def refine_settings(spec: RunSpec) -> RefineSettings | None:
    """The edge refinement of ``spec``'s map (None: the dense map)."""
    t, k = spec.transition, refine_k(spec)
    if not k:
        return None
    return RefineSettings(k, t.refine_safety, t.refine_max_error)


def fill_of(spec: RunSpec) -> Fill:
    """How ``spec``'s map is filled: the edge refinement, or every point simulated."""
    settings = refine_settings(spec)
    return DenseFill() if settings is None else RefinedFill(settings)


def transition_content(spec: RunSpec) -> dict[str, Any]:
    """Exactly what determines the transition map's content (the model's kernel version too;
    what its filling strategy adds: a refined map's settings)."""
    content = {"model": spec.model, "kernel_version": spec.dynamics.version,
               "params": spec.params,
               "axes": [{"name": a.name, "lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit}
                        for a in spec.axes],
               "tol": spec.transition.tol if spec.dynamics.has_tolerance else None}
    extra = fill_of(spec).content()
    if extra is not None:  # a dense map's key is unchanged
        content.update(extra)
    return content


@dataclass(frozen=True, eq=False)
class TransitionStage:
    """P(s, a) at every grid point of ``spec``, chunk by chunk (a chunked stage)."""

    spec: RunSpec

    name: ClassVar[str] = "transition"
    #: bumped when the meaning or format of the stored map changes (2: checksums; 3: the
    #: outcome array's ``codes`` are the model's own outcome names; 4: self-describing for a
    #: plain xr.open_zarr: the flags moved to _progress/, string units and a long_name on
    #: every array, the state_dim and <angle>_deg coordinates; 5: a refined store keeps
    #: each chunk's refinement counts in _progress/refine_stats)
    version: ClassVar[str] = "5"
    chunk_key: ClassVar[str] = "transition.chunk_points"

    def inputs(self) -> Inputs:
        return Inputs({}, transition_content(self.spec))

    @property
    def shape(self) -> tuple[int, ...]:
        return self.spec.grid.shape

    def chunk_shape(self) -> tuple[int, ...]:
        return fill_of(self.spec).chunk_shape(self.spec.grid, self.spec.transition.chunk_points)

    def task_memory_bytes(self) -> int:
        """One chunk task's peak memory, estimated per point of its chunk: 8 bytes for each
        coordinate, twice for each state (the kernel's successor and the map's), once for
        each diagnostic, 9 for the outcome (tracemalloc: 41 B per point on SLIP, 162 on the
        monoped); a refined chunk's flags and error bounds besides."""
        grid, refined = self.spec.grid, fill_of(self.spec).content() is not None
        per_point = 8 * (len(grid.axes) + 2 * grid.n_state
                         + len(self.spec.dynamics.diagnostics)) + 9
        if refined:
            per_point += 12 * grid.n_state + 2
        return math.prod(self.chunk_shape()) * per_point

    def template(self, chunk: tuple[int, ...]) -> tuple[dict[str, tuple[ArraySpec, Any]],
                                                         dict[str, Any]]:
        spec, fill = self.spec, fill_of(self.spec)
        arrays = dense_arrays(spec.grid, chunk, spec.dynamics.outcome_names,
                              spec.dynamics.diagnostics)
        arrays.update({name: (a, None) for name, a in fill.arrays(spec.grid, chunk).items()})
        return arrays, {"content": transition_content(spec)}

    def job(self, url: str, chunk: tuple[int, ...]) -> tuple[Callable[..., Any], TransitionJob]:
        spec = self.spec
        job = TransitionJob(spec.model, spec.model_module, spec.params, spec.grid,
                            spec.transition.tol, url, chunk, fill_of(spec),
                            tuple(spec.dynamics.diagnostics))
        return job.fill.task, job

    def finish(self, job: TransitionJob, results: list[Any], chunks: int,
               seconds: float) -> None:
        job.fill.finish(job, results, chunks, seconds)

    @staticmethod
    def describe(job: TransitionJob, chunk: Chunk) -> str:
        region = chunk_region(chunk, job.grid.shape, job.chunk)
        first = job.grid.points(tuple(slice(r.start, r.start + 1) for r in region))[0]
        return (f"model {job.model}, chunk {list(chunk)} from the point "
                f"{point_text(job.grid.axes, first)}")

    @staticmethod
    def chunk_of(name: str, index: tuple[int, ...]) -> Chunk | None:
        if not (name in CHUNKED or name.startswith("diag_")):
            return None
        return index[:-1] if name in COMPONENTS else index

    @staticmethod
    def invalid_chunks(url: str, known: set[Chunk]) -> set[Chunk]:
        """Chunks whose outcome still holds the fill value -1 (a deleted chunk file), or whose
        next state is not finite exactly where the outcome is ok (a chunk that is not this
        place's: copied from another chunk or store)."""
        group = cache.open_group(url)
        outcome, next_state = group["outcome"], group["next_state"]
        bad = set()
        for index in itertools.product(*(range(n) for n in outcome.cdata_shape)):
            if index in known:
                continue
            codes = outcome.blocks[index]
            finite = np.isfinite(next_state.blocks[(*index, 0)]).all(axis=-1)
            if np.any(codes == -1) or not np.array_equal(finite, codes == OK):
                bad.add(index)
        return bad


def transition_ref(spec: RunSpec) -> StoreRef:
    """Where ``spec``'s transition map is stored."""
    return chunked.chunked_ref(TransitionStage(spec), spec.stores)


class TransitionPlans(dict[str, ChunkedPlan]):
    """The plans of a run's transition stores, one per store (keyed by its URL)."""

    def of(self, spec: RunSpec) -> ChunkedPlan:
        """The plan of the store that holds ``spec``'s transition map."""
        return self[transition_ref(spec).url]


def plan_transition_stores(specs: Sequence[RunSpec]) -> TransitionPlans:
    """One plan per distinct transition store of ``specs`` (specs with equal content share
    one store)."""
    plans = TransitionPlans()
    for spec in specs:
        stage = TransitionStage(spec)
        url = chunked.chunked_ref(stage, spec.stores).url
        if url not in plans:
            plans[url] = chunked.plan(stage, spec.stores)
    return plans


def corrupt_chunks(url: str) -> set[Chunk] | Any:
    """Chunk indices (of the flags' grid) whose data fail their checksum or were lost
    (a missing chunk file, or an outcome chunk still holding the fill value -1), or ``ALL`` if
    coordinates, flags, metadata or a whole array are damaged."""
    return chunked.damaged_chunks(TransitionStage, url)

