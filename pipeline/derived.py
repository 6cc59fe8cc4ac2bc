"""The stage contract: a cached stage of the pipeline as data, and the one driver that runs it.

A stage turns complete upstream stores (and its own frozen settings) into one content-keyed
derived store. It declares what its key covers (:meth:`Stage.content`), how it computes its
result, the arrays and attributes of its store (:meth:`Stage.layout`), how it fills them and
how it reads its result back from a complete store. :func:`ensure` does everything else, the
same way for every stage: key, reuse of a usable store, compute, write (locked, the
completion flag last), and one :class:`Status`. The chunked, resumable transition store is
its own driver (:mod:`pipeline.transition_store`) and reports the same :class:`Status`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Protocol, TypeVar

import zarr

from pipeline import cache
from pipeline.cache import ArraySpec, StoreRef

R = TypeVar("R")

log = logging.getLogger("pipeline")


@dataclass(frozen=True)
class Status:
    """What a stage did in this run: its action (computed, reused), why, and how long."""

    action: str
    why: str
    seconds: float
    chunks_computed: int | None = None  #: the transition store: chunks simulated by this run
    chunks_total: int | None = None
    files: tuple[str, ...] | None = None  #: figures: the files written

    @classmethod
    def since(cls, t0: float, action: str, why: str, **extra: Any) -> Status:
        """A status whose duration runs from ``t0`` (``time.perf_counter()``) to now."""
        return cls(action, why, time.perf_counter() - t0, **extra)

    def as_dict(self) -> dict[str, Any]:
        """The report's form: the fields that are set."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if self.files is not None:
            out["files"] = list(self.files)
        return {k: v for k, v in out.items() if v is not None}


@dataclass(frozen=True)
class StoreContext:
    """Where a run keeps its stores and whether it may reuse them."""

    root: str  #: store root (local path or fsspec URL)
    model: str  #: the model's name: stores are named ``<model>-<key>.zarr``
    force: bool = False  #: recompute even complete stores


class Stage(Protocol[R]):
    """A cached stage: one derived store, keyed by exactly what determines its content."""

    name: ClassVar[str]  #: the store's directory under the root, and part of its key
    version: ClassVar[str]  #: bumped when the stage's semantics change

    def content(self) -> dict[str, Any]:
        """What the key covers: upstream store keys and the stage's own parameters."""

    def compute(self, ref: StoreRef) -> R:
        """The result (state-sized parts in memory, grid-sized parts as blocks)."""

    def layout(self, result: R) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        """The store's arrays and attributes for ``result``."""

    def write(self, group: zarr.Group, ref: StoreRef, result: R) -> None:
        """Fill the created arrays of ``group`` (at ``ref``: the store being written, maybe a
        staging copy beside the final one) with ``result``."""

    def read(self, ref: StoreRef) -> R:
        """The result, from the complete store at ``ref``."""


def content_ref(name: str, version: str, content: dict[str, Any], at: StoreContext) -> StoreRef:
    """The store of stage ``name`` (at ``version``) whose key covers ``content``."""
    return cache.store_ref(at.root, name, at.model, cache.store_key(name, version, content))


def stage_ref(stage: Stage[Any], at: StoreContext) -> StoreRef:
    """Where ``stage`` keeps its store."""
    return content_ref(stage.name, stage.version, stage.content(), at)


def ensure(stage: Stage[R], at: StoreContext) -> tuple[R, Status]:
    """Reuse the stage's store if it is complete and every chunk reads back, else compute
    its result and write the store; returns the result and what was done."""
    t0 = time.perf_counter()
    ref = stage_ref(stage, at)
    if not at.force and cache.is_usable(ref.url):
        return stage.read(ref), Status.since(t0, "reused", "complete store with this key")
    why = "force=true" if at.force else "no complete store with this key"
    result = stage.compute(ref)
    arrays, attrs = stage.layout(result)
    with cache.derived_store(ref, arrays, {"model": at.model, **attrs}) as created:
        if created is not None:  # None: another run has just completed this very store
            stage.write(*created, result)  # the group and where it is (maybe beside ref)
    return result, Status.since(t0, "computed", why)


def log_status(stage: str, status: Status, model: str = "") -> None:
    """One line in the run's log: what a stage did, why, and how long it took."""
    extra = ""
    if status.chunks_total:
        extra = f", {status.chunks_computed}/{status.chunks_total} chunks"
    where = f" [{model}]" if model else ""
    log.info("stage %s%s: %s in %.2f s (%s%s)", stage, where, status.action, status.seconds,
             status.why, extra)
