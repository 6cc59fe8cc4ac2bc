"""The transition store: plan the chunks, fan them out on Dask, resume what is missing.

Plan, then execute: the driver creates the store's template (arrays, coordinates, a
``_progress/chunk_complete`` flag per chunk), lists the chunks whose flag is unset, and maps
its filling strategy's task (:class:`pipeline.stages.transition.layout.Fill`: the dense map, or the
edge refinement of :mod:`pipeline.stages.transition.refined`) over them, every store's chunks in one
graph; each task fills its chunk and writes exactly its own region, then its flag. The store
is marked complete when every flag is set. The flags are bookkeeping, in a subgroup:
``xr.open_zarr`` of the store shows the map only.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm
from zarr.errors import ContainsGroupError

from pipeline.algorithms.grid import Grid, chunk_indices
from pipeline.config.schema import ClusterConfig
from pipeline.config.spec import RunSpec
from pipeline.stages.transition.layout import (
    PROGRESS,
    DenseFill,
    Fill,
    TransitionJob,
    dense_arrays,
)
from pipeline.stages.transition.refine import RefineSettings, auto_k
from pipeline.stages.transition.refined import RefinedFill
from pipeline.stores import cache, locks
from pipeline.stores.cache import StoreRef
from pipeline.stores.derived import Status

if TYPE_CHECKING:
    from distributed import Client

log = logging.getLogger(__name__)

STAGE = "transition"
VERSION = "4"  # bump when the meaning or format of the stored map changes (2: checksums;
# 3: the outcome array's ``codes`` are the model's own outcome names; 4: self-describing for
# a plain xr.open_zarr: the flags moved to _progress/, string units and a long_name on every
# array, the state_dim and <angle>_deg coordinates)

__all__ = ["PROGRESS", "TransitionPlan", "compute_transition_stores", "corrupt_chunks",
           "plan_transition_stores", "transition_ref"]


def refine_k(spec: RunSpec) -> int:
    """The refinement's k of ``spec``'s map (0: dense): ``transition.refine``, or when null
    the automatic choice for its grid (:func:`pipeline.stages.transition.refine.auto_k`)."""
    k = spec.transition.refine
    return auto_k(spec.grid.shape) if k is None else k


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
               "tol": spec.transition.tol}
    extra = fill_of(spec).content()
    if extra is not None:  # a dense map's key is unchanged
        content.update(extra)
    return content


def make_job(spec: RunSpec, url: str, chunk: tuple[int, ...]) -> TransitionJob:
    return TransitionJob(spec.model, spec.model_module, spec.params, spec.grid,
                         spec.transition.tol, url, chunk, fill_of(spec),
                         tuple(spec.dynamics.diagnostics))


def transition_ref(spec: RunSpec) -> StoreRef:
    key = cache.store_key(STAGE, VERSION, transition_content(spec))
    return cache.store_ref(spec.context.store_root, STAGE, spec.model, key)


def _create(ref: StoreRef, grid: Grid, chunk: tuple[int, ...], attrs: dict[str, Any],
            replace: bool, outcome_names: Mapping[int, str], diagnostics: Mapping[str, str],
            fill: Fill) -> None:
    """The store's template: coordinates, empty arrays, unset flags; ``template_complete`` last."""
    group = cache.create_group(ref, {**attrs, "chunk": list(chunk)}, replace=replace)
    arrays = dense_arrays(grid, chunk, outcome_names, diagnostics)
    arrays.update({name: (a, None) for name, a in fill.arrays(grid, chunk).items()})
    cache.create_arrays(group, {name: a for name, (a, _) in arrays.items()})
    for name, (_, values) in arrays.items():
        if values is not None:
            group[name][...] = values
    group["_progress"].attrs["description"] = (
        "bookkeeping of the pipeline: chunk_complete[i] = 1 once chunk i of every array is "
        "written (a killed run resumes the others)")
    group.attrs["arrays"] = sorted(arrays)
    group.attrs["template_complete"] = True  # a run killed before this starts over


@dataclass(frozen=True)
class TransitionPlan:
    """The store to fill and the chunks still to compute (empty: reuse the store); the job
    writes to ``job.url``, beside ``ref`` when it replaces a complete store."""

    ref: StoreRef
    job: TransitionJob
    todo: tuple[tuple[int, ...], ...]
    total: int
    why: str
    plan_seconds: float = 0.0  #: deciding reuse (reading and checking the store)

    def status(self, graph_seconds: float, n_computed: int = 1) -> Status:
        """What this run did to the store: reused (in the time its planning took), or
        computed (the chunks it lacked) in the one graph of the ``n_computed`` stores that
        lacked chunks (``graph_seconds``: that graph's time, shared by all of them)."""
        if not self.todo:
            return Status("reused", self.why, self.plan_seconds, chunks_computed=0,
                          chunks_total=self.total)
        why = self.why if n_computed <= 1 else (
            f"{self.why}; in one graph with {n_computed - 1} other stores, its time shared")
        return Status("computed", why, self.plan_seconds + graph_seconds,
                      chunks_computed=len(self.todo), chunks_total=self.total)


class TransitionPlans(dict[str, TransitionPlan]):
    """The plans of a run's transition stores, one per store (keyed by its URL)."""

    def of(self, spec: RunSpec) -> TransitionPlan:
        """The plan of the store that holds ``spec``'s transition map."""
        return self[transition_ref(spec).url]


def plan_transition_stores(specs: Sequence[RunSpec]) -> TransitionPlans:
    """One plan per distinct transition store of ``specs`` (specs with equal content share
    one store)."""
    plans = TransitionPlans()
    for spec in specs:
        url = transition_ref(spec).url
        if url not in plans:
            plans[url] = plan_transition_store(spec)
    return plans


def plan_transition_store(spec: RunSpec) -> TransitionPlan:
    """Decide reuse / resume / start over, create the template if needed, list missing chunks.

    Locked (:func:`locks.store_lock`): a template without ``template_complete`` is a killed
    run's only while no other run holds the lock, so planning never removes a template that
    another run is still creating. Two runs of one config both compute the missing chunks
    (identical bytes, each file replaced atomically); the first to finish marks the store
    complete, and a complete store is left alone."""
    t0 = time.perf_counter()
    ref = transition_ref(spec)
    with locks.store_lock(ref.url):
        plan = _plan(spec, ref)
    return dataclasses.replace(plan, plan_seconds=time.perf_counter() - t0)


def _plan(spec: RunSpec, ref: StoreRef) -> TransitionPlan:
    grid = spec.grid
    chunk = fill_of(spec).chunk_shape(grid, spec.transition.chunk_points)
    locks.remove_stale_staging(ref.url)  # a killed force=true run's replacement
    attrs = cache.read_attrs(ref.url)
    damaged = False
    if attrs.get("complete") and not spec.context.force:
        chunk = tuple(attrs["chunk"])
        job = make_job(spec, ref.url, chunk)
        corrupt = corrupt_chunks(ref.url)
        if not corrupt:
            return TransitionPlan(ref, job, (), len(chunk_indices(grid.shape, chunk)),
                                  "complete store with this key")
        if corrupt is not ALL:  # recompute exactly the damaged chunks
            group = cache.open_group(ref.url, mode="r+")
            group.attrs["complete"] = False  # first: a kill from here on leaves it incomplete
            for index in corrupt:
                group[PROGRESS][index] = 0
            log.warning("transition store %s: %d corrupt chunks (checksums); recomputing them",
                        ref.url, len(corrupt))
            return TransitionPlan(ref, job, tuple(sorted(corrupt)),
                                  len(chunk_indices(grid.shape, chunk)),
                                  f"recomputing {len(corrupt)} corrupt chunks (checksums)")
        damaged = True  # coordinates, flags or metadata: start over
    if spec.context.force:
        why = "force=true"
    elif not attrs:
        why = "no store with this key"
    elif damaged:
        why = "the store's template is corrupt (checksums); starting over"
    elif not attrs.get("template_complete"):
        why = "a run was killed while creating this store; starting over"
    elif tuple(attrs.get("chunk", ())) != chunk:
        why = "incomplete store with other chunking; starting over"
    else:
        why = None
    target = ref
    if why is not None:
        meta = {"model": spec.model, "content": transition_content(spec),
                "config": spec.stores.config}
        if attrs.get("complete"):  # force=true (or damage): other runs may be reading it, so
            # the new store is written beside it and swapped in when complete (_finish)
            target = StoreRef(ref.stage, ref.key, locks.staging_url(ref.url))
        try:
            # replace debris without a root zarr.json too (a run killed while creating or
            # removing the store): zarr's exclusive create refused it (FileExistsError, taken
            # below for another run's store), and every later run failed to open it
            _create(target, grid, chunk, meta,
                    replace=target.url != ref.url or spec.context.force
                    or cache.occupied(ref.url),
                    outcome_names=spec.dynamics.outcome_names,
                    diagnostics=spec.dynamics.diagnostics, fill=fill_of(spec))
        except (FileExistsError, ContainsGroupError):  # another run created it meanwhile
            # (only where store_lock cannot lock: not on the local file system)
            why = None
    done = cache.open_group(target.url)[PROGRESS][...]
    todo = tuple(i for i in chunk_indices(grid.shape, chunk) if not done[i])
    if why is None:
        why = f"resumed an incomplete store: {len(todo)} of {done.size} chunks missing"
    job = make_job(spec, target.url, chunk)
    return TransitionPlan(ref, job, todo, int(done.size), why)


ALL: Any = object()  # sentinel: the whole store is unusable


def corrupt_chunks(url: str) -> set[tuple[int, ...]] | Any:
    """Chunk indices (of the flags' grid) whose data fail their checksum or were lost
    (a missing chunk file, or an outcome chunk still holding the fill value -1), or ``ALL`` if
    coordinates, flags, metadata or a whole array are damaged."""
    bad = cache.verify_group(url)
    if any(index == () or name in ("<metadata>", PROGRESS) or not (
            name in ("next_state", "outcome", "simulated", "fill_error")
            or name.startswith("diag_"))
           for name, index, _ in bad):
        return ALL
    out = {index[:-1] if name in ("next_state", "fill_error") else index
           for name, index, _ in bad}
    outcome = cache.open_group(url)["outcome"]
    for index in itertools.product(*(range(n) for n in outcome.cdata_shape)):
        if index not in out and np.any(outcome.blocks[index] == -1):  # a deleted chunk file
            out.add(index)
    return out


def execute_transition_plans(plans: list[TransitionPlan], client: Client,
                             progress: bool) -> None:
    """Fan the missing chunks of every plan out on ``client`` at once (one graph, each chunk
    its filling strategy's task); mark each store complete as soon as all its chunks are in."""
    from distributed import as_completed

    t0 = time.perf_counter()
    pending = {p.ref.url: len(p.todo) for p in plans}
    by_url = {p.ref.url: p for p in plans}
    results: dict[str, list[Any]] = {p.ref.url: [] for p in plans}
    futures, owner = [], {}
    for plan in plans:
        submitted = client.map(plan.job.fill.task, list(plan.todo), job=plan.job, pure=False)
        futures += submitted
        owner.update({f.key: plan.ref.url for f in submitted})
    total = sum(p.total for p in plans)
    bar = tqdm(total=total, initial=total - len(futures), unit="chunk", disable=not progress,
               desc=f"{STAGE} ({len(plans)} stores)", file=sys.stderr)
    completed = as_completed(futures)
    futures.clear()  # hold no finished future: a lost worker's finished chunks must not be
    # recomputed (the scheduler reruns lost results that a client still references)
    for future in completed:
        url = owner[future.key]
        results[url].append(future.result())  # re-raises a worker's error here
        future.release()
        bar.update(1)
        pending[url] -= 1
        if pending[url] == 0:
            plan = by_url[url]
            plan.job.fill.finish(plan.job, results.pop(url), plan.total,
                                 time.perf_counter() - t0)
            _finish(plan)
    bar.close()


def compute_transition_stores(plans: list[TransitionPlan], cluster: ClusterConfig,
                              progress: bool, client: Callable[[], Client] | None = None
                              ) -> None:
    """Compute what the plans lack, all in one Dask graph (no cluster if nothing is missing).

    ``client``: a function returning an open client to reuse (e.g. across the iterations of
    an optimization); by default a client for ``cluster`` is opened for this call only."""
    todo = [p for p in plans if p.todo]
    for plan in plans:
        if not plan.todo and not cache.is_complete(plan.ref.url):
            _finish(plan)  # killed after its last chunk but before it was marked complete
    if todo and client is not None:
        execute_transition_plans(todo, client(), progress)
    elif todo:
        from pipeline.execution.cluster import dask_client  # Dask only when there is work for it

        with dask_client(cluster) as opened:
            execute_transition_plans(todo, opened, progress)


def _finish(plan: TransitionPlan) -> None:
    """Mark the filled store complete; a replacement written beside the store is swapped in."""
    if not cache.open_group(plan.job.url)[PROGRESS][...].all():
        raise RuntimeError(f"{plan.ref.url}: chunks missing after the fan-out")
    cache.mark_complete(plan.job.url)
    locks.swap_in(plan.job.url, plan.ref.url)

