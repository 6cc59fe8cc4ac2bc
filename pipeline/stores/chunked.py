"""The chunked mode of the stage contract: a store filled chunk by chunk, each chunk by one
task that writes exactly its own region and then its flag, resumable after a kill.

Plan, then execute. :func:`plan` decides, under the store's lock, what this run does with a
chunked stage's store: reuse it (complete, and every chunk reads back), recompute exactly its
damaged chunks, resume it (the chunks whose flag is unset), or start over (no store, a
template a run was killed while creating, other chunking, damage outside the chunked arrays;
force=true writes the replacement beside a complete store, which other runs may be reading).
The template holds the arrays, their coordinates and :data:`PROGRESS` (one flag per chunk);
``template_complete`` is its last write. An executor
(:func:`pipeline.execution.fan_out.fan_out`) runs the tasks of every plan in one graph and
calls :func:`finish` per store: the stage's own last word, then the completion flag (last)
and the swap-in of a replacement. The key is the stage contract's: derived from the declared
inputs (:func:`pipeline.stores.derived.inputs_ref`), as for every store.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from zarr.errors import ContainsGroupError

from pipeline.algorithms.grid import chunk_indices
from pipeline.stores import cache, locks, manifest
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs, Status, StoreContext, inputs_ref

log = logging.getLogger("pipeline")

PROGRESS = "_progress/chunk_complete"  #: one flag per chunk, set after the chunk's data
#: per chunk, the digest of each chunked array's chunk (``chunked_arrays``), bound to its
#: place (:func:`pipeline.stores.manifest.chunk_digest`): written by the chunk's task before
#: its flag, so a killed store's written chunks are checked against their places on resume
DIGESTS = "_progress/chunk_digest"

ALL: Any = object()  #: :func:`damaged_chunks`' answer when the whole store is unusable

Chunk = tuple[int, ...]  #: a chunk's index on the flags' grid


class ChunkedStage(Protocol):
    """A cached stage whose store is filled chunk by chunk (the transition map)."""

    name: ClassVar[str]  #: the store's directory under the root, and part of its key
    version: ClassVar[str]  #: bumped when the stored content's meaning or format changes

    def inputs(self) -> Inputs:
        """The stores it reads and its own parameters: the key covers exactly these."""

    @property
    def shape(self) -> tuple[int, ...]:
        """The grid the chunks tile."""

    def chunk_shape(self) -> tuple[int, ...]:
        """The chunks of a new store (a store being resumed keeps its own)."""

    def template(self, chunk: tuple[int, ...]) -> tuple[dict[str, tuple[ArraySpec, Any]],
                                                         dict[str, Any]]:
        """The store's arrays with the values of those written with the template (None:
        written chunk by chunk; :data:`PROGRESS` among them), and its attributes."""

    def job(self, url: str, chunk: tuple[int, ...]) -> tuple[Callable[..., Any], Any]:
        """The task of one chunk, ``task(index, job=job)`` on a worker (it writes the chunk's
        region of the store at ``url``, then its flag), and its job (frozen, picklable)."""

    def finish(self, job: Any, results: list[Any], chunks: int, seconds: float) -> None:
        """After the tasks of this run's chunks are in (their results): the stage's last word
        before the store is marked complete."""

    #: the key that sets its chunks' size (named when a chunk task would not fit a worker)
    chunk_key: ClassVar[str]

    def task_memory_bytes(self) -> int:
        """One chunk task's peak memory, estimated."""

    @staticmethod
    def describe(job: Any, chunk: Chunk) -> str:
        """The chunk for a person: the model, its index and where it lies (its first point)."""

    @staticmethod
    def chunk_of(name: str, index: tuple[int, ...]) -> Chunk | None:
        """The chunk that array chunk ``index`` of array ``name`` belongs to (None: not a
        chunked array: damage there is the template's)."""

    @staticmethod
    def invalid_chunks(url: str, known: set[Chunk]) -> set[Chunk]:
        """Chunks not in ``known`` (damaged already: not read again) whose checksums hold but
        whose data break the stage's own invariants (e.g. a deleted chunk file read back as
        the fill value, a chunk copied from another place)."""


@dataclass(frozen=True)
class ChunkedPlan:
    """What this run does to one chunked store: the chunks still to compute (empty: reuse
    it), written through ``job`` to ``url`` (beside ``ref`` when it replaces a complete
    store)."""

    stage: ChunkedStage
    ref: StoreRef
    url: str
    task: Callable[..., Any]
    job: Any
    todo: tuple[Chunk, ...]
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


def chunked_ref(stage: ChunkedStage, at: StoreContext) -> StoreRef:
    """Where ``stage`` keeps its store."""
    return inputs_ref(stage.name, stage.version, stage.inputs(), at)


def plan(stage: ChunkedStage, at: StoreContext) -> ChunkedPlan:
    """Decide reuse / recompute damaged chunks / resume / start over, create the template if
    needed, list the missing chunks.

    Locked (:func:`pipeline.stores.locks.store_lock`): a template without
    ``template_complete`` is a killed run's only while no other run holds the lock, so
    planning never removes a template that another run is still creating. Two runs of one
    config both compute the missing chunks (identical bytes, each file replaced atomically);
    the first to finish marks the store complete, and a complete store is left alone."""
    t0 = time.perf_counter()
    ref = chunked_ref(stage, at)
    with locks.store_lock(ref.url):
        planned = _plan(stage, ref, at)
    return dataclasses.replace(planned, plan_seconds=time.perf_counter() - t0)


def _plan(stage: ChunkedStage, ref: StoreRef, at: StoreContext) -> ChunkedPlan:
    chunk = stage.chunk_shape()
    locks.remove_stale_staging(ref.url)  # a killed force=true run's replacement
    attrs = cache.read_attrs(ref.url)
    # a complete store's damage first: a damaged store's attributes (its chunking) lie
    corrupt = damaged_chunks(stage, ref.url) if attrs.get("complete") and not at.force \
        else None
    damaged = corrupt is ALL  # coordinates, flags or metadata: start over, in this run's chunks
    if corrupt is not None and not damaged:
        chunk = tuple(attrs["chunk"])
        task, job = stage.job(ref.url, chunk)
        total = len(chunk_indices(stage.shape, chunk))
        if not corrupt:
            return ChunkedPlan(stage, ref, ref.url, task, job, (), total,
                               "complete store with this key")
        group = cache.open_group(ref.url, mode="r+")  # recompute exactly the damaged chunks
        for index in corrupt:  # first: a kill from here on leaves them unflagged
            group[PROGRESS][index] = 0
        group.attrs["complete"] = False
        log.warning("%s store %s: %d corrupt chunks (checksums); recomputing them",
                    stage.name, ref.url, len(corrupt))
        return ChunkedPlan(stage, ref, ref.url, task, job, tuple(sorted(corrupt)), total,
                           f"recomputing {len(corrupt)} corrupt chunks (checksums)")
    if at.force:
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
        why = _resume_damage(stage, ref.url)
    target = ref
    if why is not None:
        if attrs.get("complete"):  # force=true (or damage): other runs may be reading it, so
            # the new store is written beside it and swapped in when complete (finish)
            target = StoreRef(ref.stage, ref.key, locks.staging_url(ref.url))
        try:
            # replace debris without a root zarr.json too (a run killed while creating or
            # removing the store): zarr's exclusive create refused it (FileExistsError, taken
            # below for another run's store), and every later run failed to open it
            _create(stage, target, chunk, at, replace=target.url != ref.url or at.force
                    or cache.occupied(ref.url))
        except (FileExistsError, ContainsGroupError):  # another run created it meanwhile
            # (only where store_lock cannot lock: not on the local file system)
            why = None
    done = cache.open_group(target.url)[PROGRESS][...]
    todo = tuple(i for i in chunk_indices(stage.shape, chunk) if not done[i])
    if why is None:
        why = f"resumed an incomplete store: {len(todo)} of {done.size} chunks missing"
    task, job = stage.job(target.url, chunk)
    return ChunkedPlan(stage, ref, target.url, task, job, todo, int(done.size), why)


def _resume_damage(stage: ChunkedStage, url: str) -> str | None:
    """Check an incomplete store before resuming it: why it must start over (damaged
    metadata, template or flags), or None after unsetting the flag of every flagged chunk
    whose data are damaged (so it is computed again, never marked complete unread)."""
    why, damaged = resume_damage(stage, url)
    if why is not None:
        return why
    group = cache.open_group(url, mode="r+")
    for index in damaged:
        group[PROGRESS][index] = 0
    if damaged:
        log.warning("%s store %s: %d written chunks damaged; computing them again",
                    stage.name, url, len(damaged))
    return None


def resume_damage(stage: ChunkedStage | type, url: str) -> tuple[str | None, set[Chunk]]:
    """What is damaged in an incomplete store (read only): why it must start over (None: it
    can be resumed), and the written (flagged) chunks whose data are damaged (checksums, the
    stage's invariants). A chunk not yet written is no damage: its files are missing and its
    flag unset."""
    bad = cache.verify_group(url)
    template = [(name, why) for name, index, why in bad
                if index == () or name == "<metadata>"
                or (name == PROGRESS and why != "missing chunk file")
                or (name != PROGRESS and _chunk_of(stage, name, index) is None)]
    if template:
        name, why = template[0]
        return f"the incomplete store is damaged ({name}: {why}); starting over", set()
    done = cache.open_group(url)[PROGRESS][...]
    written = {c for c in np.ndindex(done.shape) if done[c]}
    damaged = {_chunk_of(stage, name, index) for name, index, _ in bad
               if name != PROGRESS} & written
    damaged |= _unsealed(url, written - damaged)  # valid chunks, but another place's
    damaged |= stage.invalid_chunks(url, damaged | (set(np.ndindex(done.shape)) - written))
    return None, damaged


def _create(stage: ChunkedStage, ref: StoreRef, chunk: tuple[int, ...], at: StoreContext,
            replace: bool) -> None:
    """The store's template: coordinates, empty arrays, unset flags; ``template_complete``
    last (a run killed before it starts over)."""
    arrays, attrs = stage.template(chunk)
    group = cache.create_group(ref, {"model": at.model, **attrs, "config": at.config,
                                     "chunk": list(chunk)}, replace=replace)
    cache.create_arrays(group, {name: a for name, (a, _) in arrays.items()})
    for name, (_, values) in arrays.items():
        if values is not None:
            group[name][...] = values
    chunked = sorted(n for n, (_, values) in arrays.items() if values is None and n != PROGRESS)
    flags = arrays[PROGRESS][0]
    cache.create_arrays(group, {DIGESTS: ArraySpec(
        [*flags.dims, "chunked_array"], (*flags.shape, len(chunked)), "uint64",
        (*(1,) * len(flags.shape), len(chunked)), fill_value=0,
        attrs={"long_name": "digest of each chunked array's chunk, bound to its place",
               "units": "1", "chunked_arrays": chunked})})
    group[PROGRESS.split("/")[0]].attrs["description"] = (
        "bookkeeping of the pipeline: chunk_complete[i] = 1 once chunk i of every array is "
        "written (a killed run resumes the others); chunk_digest[i] binds those chunks to "
        "their places")
    group.attrs["arrays"] = sorted([*arrays, DIGESTS])
    group.attrs["chunked_arrays"] = chunked
    group.attrs["template_complete"] = True


def seal(url: str, index: Chunk) -> None:
    """Bind chunk ``index``, just written by its task, to its place (the digests of its
    arrays' chunks in :data:`DIGESTS`), then set its flag (a killed task leaves neither)."""
    group = cache.open_group(url, mode="r+")
    group[DIGESTS][index] = _chunk_digests(url, group, index)
    group[PROGRESS][index] = 1


def _chunk_digests(url: str, group: Any, index: Chunk) -> np.ndarray:
    """The digests of chunk ``index``'s files, one per chunked array (0: a file missing)."""
    key, names = str(group.attrs["key"]), list(group.attrs["chunked_arrays"])
    files = []
    for name in names:
        arr = group[name]
        files.append((name, arr.metadata.encode_chunk_key(
            (*index, *(0,) * (arr.ndim - len(index))))))
    return np.array([int(d, 16) if d else 0 for d in manifest.file_digests(url, key, files)],
                    dtype=np.uint64)


def _unsealed(url: str, chunks: set[Chunk]) -> set[Chunk]:
    """Of the written ``chunks``, those whose files are not the ones their task sealed."""
    group = cache.open_group(url)
    out = set()
    for index in chunks:
        try:
            sealed = group[DIGESTS][index]
        except Exception:  # the digests' own chunk is damaged: redo the chunk
            out.add(index)
            continue
        if not np.array_equal(sealed, _chunk_digests(url, group, index)) or not sealed.all():
            out.add(index)
    return out


def _chunk_of(stage: ChunkedStage | type, name: str, index: tuple[int, ...]) -> Chunk | None:
    """The chunk of array chunk ``index`` of ``name`` (the digests' too), None: not chunked."""
    return index[:-1] if name == DIGESTS else stage.chunk_of(name, index)


def damaged_chunks(stage: ChunkedStage | type, url: str) -> set[Chunk] | Any:
    """The chunks (on the flags' grid) whose data are not those bound to their place (a
    complete store) or fail their checksum or the stage's invariants (an incomplete one), or
    :data:`ALL` if coordinates, flags, metadata or a whole array are damaged."""
    out: set[Chunk] = set()
    for name, index, _ in cache.verify_group(url):
        chunk = None if index == () or name in ("<metadata>", PROGRESS) else \
            _chunk_of(stage, name, index)
        if chunk is None:
            return ALL
        out.add(chunk)
    if cache.is_complete(url):  # bound when completed, its invariants checked before
        return out
    return out | stage.invalid_chunks(url, out)


def finish(planned: ChunkedPlan, results: list[Any], seconds: float) -> None:
    """After this run's tasks of the store are in: the stage's last word, then the store
    marked complete (every flag set, checked) and a replacement swapped in.

    The last word is written under the store's lock, and never to a store that another run
    (of the same config) has completed meanwhile: that store is bound as it is."""
    with locks.store_lock(planned.url):
        if not cache.is_complete(planned.url):
            planned.stage.finish(planned.job, results, planned.total, seconds)
    complete_flagged(planned)


def complete_flagged(planned: ChunkedPlan) -> None:
    """Mark the filled store complete; a replacement written beside the store is swapped in."""
    if not cache.open_group(planned.url)[PROGRESS][...].all():
        raise RuntimeError(f"{planned.ref.url}: chunks missing after the fan-out")
    cache.mark_complete(planned.url)
    locks.swap_in(planned.url, planned.ref.url)

