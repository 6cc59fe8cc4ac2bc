"""The stage contract: a cached stage of the pipeline as data, and the one driver that runs it.

A stage turns complete upstream stores (and its own frozen settings) into one content-keyed
derived store. It declares what it reads (:meth:`Stage.inputs`: the upstream stores and its
own parameters), how it computes its result, the arrays and attributes of its store
(:meth:`Stage.layout`), how it fills them and how it reads its result back from a complete
store. :func:`ensure` does everything else, the same way for every stage: the key (derived
from the declared inputs, :func:`input_content`: never written by hand), reuse of a usable
store, compute, write (locked, the completion flag last), and one :class:`Status`. While
the stage computes, writes or reads, opening a store it did not declare is an error
(:class:`pipeline.stores.cache.UndeclaredInput`), so its key covers everything it read. A store
filled chunk by chunk (the transition map) keeps the chunked mode of the same contract
(:mod:`pipeline.stores.chunked`): the key derived the same way, the same :class:`Status`.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol, TypeVar

import zarr

from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef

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

    def log(self, stage: str, model: str = "") -> Status:
        """One line in the run's log: what ``stage`` did (for ``model``), why, how long."""
        extra = ""
        if self.chunks_total:
            extra = f", {self.chunks_computed}/{self.chunks_total} chunks"
        where = f" [{model}]" if model else ""
        log.info("stage %s%s: %s in %.2f s (%s%s)", stage, where, self.action, self.seconds,
                 self.why, extra)
        return self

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
    #: the run's resolved config as JSON: recorded in every store it writes (``config``)
    provenance: str = "{}"

    @property
    def config(self) -> dict[str, Any]:
        """The run's resolved config (provenance, not content)."""
        return json.loads(self.provenance)


@dataclass(frozen=True)
class Inputs:
    """What a stage reads: the upstream stores by name (a name may hold a group of stores,
    name -> store), and its own parameters (the part of the config that decides its content;
    settings that change only how it is computed stay out)."""

    stores: Mapping[str, StoreRef | Mapping[str, StoreRef]] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)

    def refs(self) -> list[StoreRef]:
        """Every store read."""
        return [r for v in self.stores.values()
                for r in ([v] if isinstance(v, StoreRef) else v.values())]


def input_content(inputs: Inputs) -> dict[str, Any]:
    """What a stage's key covers: the key of every store it reads, except one that another
    store it reads already covers (the viable sets' key covers the transition map's), and its
    parameters."""
    refs = inputs.refs()
    covered = frozenset().union(*(r.covers for r in refs))
    out: dict[str, Any] = {}
    for name, value in inputs.stores.items():
        if isinstance(value, StoreRef):
            if value.key not in covered:
                out[name] = value.key
        else:
            out[name] = {k: r.key for k, r in value.items()}
    clash = set(out) & set(inputs.params)
    if clash:
        raise ValueError(f"a store and a parameter share the name {sorted(clash)[0]!r}")
    return {**out, **inputs.params}


def input_covers(inputs: Inputs) -> frozenset[str]:
    """The keys that a key derived from ``inputs`` covers."""
    refs = inputs.refs()
    return frozenset(r.key for r in refs).union(*(r.covers for r in refs))


class Stage(Protocol[R]):
    """A cached stage: one derived store, keyed by exactly what it reads."""

    name: ClassVar[str]  #: the store's directory under the root, and part of its key
    version: ClassVar[str]  #: bumped when the stage's semantics change

    def inputs(self) -> Inputs:
        """The stores it reads and its own parameters: the key covers exactly these."""

    def compute(self, ref: StoreRef) -> R:
        """The result (state-sized parts in memory, grid-sized parts as blocks)."""

    def layout(self, result: R) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        """The store's arrays and attributes for ``result``."""

    def write(self, group: zarr.Group, ref: StoreRef, result: R) -> None:
        """Fill the created arrays of ``group`` (at ``ref``: the store being written, maybe a
        staging copy beside the final one) with ``result``."""

    def read(self, ref: StoreRef) -> R:
        """The result, from the complete store at ``ref``."""


def inputs_ref(name: str, version: str, inputs: Inputs, at: StoreContext) -> StoreRef:
    """The store of stage ``name`` (at ``version``) that reads ``inputs``."""
    content, covers = input_content(inputs), input_covers(inputs)
    return cache.store_ref(at.root, name, at.model, cache.store_key(name, version, content),
                           covers)


def stage_ref(stage: Stage[Any], at: StoreContext) -> StoreRef:
    """Where ``stage`` keeps its store."""
    return inputs_ref(stage.name, stage.version, stage.inputs(), at)


def ensure(stage: Stage[R], at: StoreContext) -> tuple[R, Status]:
    """Reuse the stage's store if it is complete and every chunk reads back, else compute
    its result and write the store; returns the result and what was done. The stage may
    open its declared inputs and its own store only."""
    t0 = time.perf_counter()
    inputs = stage.inputs()
    ref = inputs_ref(stage.name, stage.version, inputs, at)
    upstream = {k: r.url for k, r in _flat(inputs).items()}  # every store read, by name
    reads = cache.declared_reads(stage.name, [*upstream.values(), ref.url])
    why = "force=true" if at.force else cache.unusable(ref.url)
    if why is None:
        with reads:
            result = stage.read(ref)
        return result, Status.since(t0, "reused", "complete store with this key")
    with reads:
        result = stage.compute(ref)
        arrays, attrs = stage.layout(result)
    with cache.derived_store(ref, arrays, {"model": at.model, "upstream": upstream,
                                           "config": at.config, **attrs}) as created:
        if created is not None:  # None: another run has just completed this very store
            with cache.declared_reads(stage.name, [*upstream.values(), ref.url,
                                                   created[1].url]):
                stage.write(*created, result)  # the group and where it is (maybe beside ref)
    return result, Status.since(t0, "computed", why)


def _flat(inputs: Inputs) -> dict[str, StoreRef]:
    """The stores read, by name (``group/member`` for a group's)."""
    out: dict[str, StoreRef] = {}
    for name, value in inputs.stores.items():
        if isinstance(value, StoreRef):
            out[name] = value
        else:
            out.update({f"{name}/{k}": r for k, r in value.items()})
    return out
