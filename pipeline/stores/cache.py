"""Content-keyed Zarr stores: keys, layout, completion.

A store's key is a hash of exactly what determines its content: the stage name and its
version string (bumped when the stage's semantics change), the model's parameters, the grid,
the stage's own parameters, and the keys of its upstream stores. The store lives at
``<root>/<stage>/<model>-<key>.zarr`` and records the key, the resolved config and package
versions in its attributes. ``complete: true`` is written last, after the data and the
consolidated metadata, so a store killed at any moment is never taken for complete.

Every chunk of every array is written, even one that holds only the fill value (zarr would
skip it: then a deleted chunk file reads back as the fill value, silently), and carries a
crc32c checksum (the last codec of its chain), so a missing, truncated or bit-flipped chunk
is damage, never data. A store lists the arrays it must hold (``arrays`` in its
attributes). :func:`verify_group` checks every array and every chunk of a store and lists
what is damaged, and a store with damage is never reused (:func:`is_usable`). Bookkeeping
arrays live in a subgroup (the transition store's ``_progress/chunk_complete``): a plain
``xr.open_zarr`` of the root shows the data only, and :func:`verify_group` checks them too.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import itertools
import json
import logging
import warnings
from collections.abc import Iterable, Iterator
from contextvars import ContextVar
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any

import fsspec
import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec

from pipeline.stores import manifest
from pipeline.stores.files import remove
from pipeline.stores.locks import remove_stale_staging, staging_url, store_lock, swap_in

log = logging.getLogger(__name__)

# every process that writes a store imports this module (the driver and every Dask worker)
zarr.config.set({"array.write_empty_chunks": True})

CHECKSUM = Crc32cCodec()  #: last codec of every array: a corrupt chunk cannot decode
DERIVED_CODECS = (ZstdCodec(level=3), CHECKSUM)  #: compressors of the small derived stores

PACKAGES = ("viability-sweeps", "numpy", "scipy", "numba", "zarr", "dask", "distributed")


def store_key(stage: str, version: str, content: dict[str, Any]) -> str:
    """Hex digest (20 chars) of the canonical JSON of stage, version and content."""
    payload = {"stage": stage, "version": version, "content": _plain(content)}
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _plain(value: Any) -> Any:
    """JSON-ready: dataclasses to dicts, tuples to lists, numpy scalars to Python numbers.

    json writes floats with repr, so the key is exact; the schemas coerce 1860 to 1860.0."""
    if is_dataclass(value) and not isinstance(value, type):
        return _plain(asdict(value))
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class StoreRef:
    """Where a store lives and what it holds."""

    stage: str
    key: str
    url: str
    #: the keys of every store this one's key covers (its inputs, and theirs)
    covers: frozenset[str] = field(default=frozenset(), compare=False)


def store_ref(root: str, stage: str, model: str, key: str,
              covers: frozenset[str] = frozenset()) -> StoreRef:
    return StoreRef(stage, key, f"{root.rstrip('/')}/{stage}/{model}-{key}.zarr", covers)


class UndeclaredInput(RuntimeError):
    """A stage opened a store that is not among the inputs it declared (its key would not
    cover what it read)."""


#: while a stage computes, writes or reads back: its name and the stores it may open
_declared: ContextVar[tuple[str, tuple[str, ...]] | None] = ContextVar("declared",
                                                                       default=None)


@contextlib.contextmanager
def declared_reads(stage: str, urls: Iterable[str]) -> Iterator[None]:
    """Within this block (in this thread), opening any store but those at ``urls`` (and
    replacements written beside them) raises :class:`UndeclaredInput`."""
    token = _declared.set((stage, tuple(u.rstrip("/") for u in urls)))
    try:
        yield
    finally:
        _declared.reset(token)


def _check_declared(url: str) -> None:
    declared = _declared.get()
    if declared is None or ".zarr" not in url:
        return
    stage, allowed = declared
    if not any(url.rstrip("/").startswith(a) for a in allowed):
        raise UndeclaredInput(f"stage {stage} opened {url}, which is not among the inputs it "
                              "declares (Stage.inputs): its key would not cover what it read")


@functools.cache
def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a store's content (recorded in its attributes)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def exists(url: str) -> bool:
    fs, path = fsspec.core.url_to_fs(url)
    return fs.exists(f"{path}/zarr.json")


def open_group(url: str, mode: str = "r") -> zarr.Group:
    _check_declared(url)
    return zarr.open_group(url, mode=mode, zarr_format=3)


def read_attrs(url: str) -> dict[str, Any]:
    """The store's attributes; empty if there is no store, or if its root metadata cannot be
    read (a damaged store is a missing one: the next run replaces it)."""
    if not exists(url):
        return {}
    try:
        return dict(open_group(url).attrs)
    except Exception as exc:  # truncated or undecodable zarr.json
        log.warning("store %s: unreadable metadata (%s); treated as missing", url,
                    f"{type(exc).__name__}: {exc}".splitlines()[0])
        return {}


def metadata_damage(url: str) -> str | None:
    """Why the root metadata of the store at ``url`` cannot be read (None: it can)."""
    try:
        open_group(url).attrs.asdict()
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}".splitlines()[0]
    return None


def is_complete(url: str) -> bool:
    """True iff the store exists and was marked complete."""
    return bool(read_attrs(url).get("complete", False))


def verify_group(url: str, only: str | None = None) -> list[tuple[str, tuple[int, ...], str]]:
    """(array, chunk index, reason) of everything damaged in the store at ``url`` (or, with
    ``only``, below that member: e.g. a subgroup): undecodable metadata (the root's, or an
    array's or subgroup's own ``zarr.json`` behind the root's consolidated copy), a store that
    is not the one its path names (``<identity>``), an array it lists but lacks (index
    ``()``), a missing chunk file, a checksum mismatch (bit flip) or a truncated chunk."""
    try:
        group = open_group(url)
        arrays = all_arrays(group)
        members = sorted(group.members(max_depth=None))
        if only is not None:
            def inside(name: str) -> bool:
                return name == only or name.startswith(f"{only}/")
            arrays = [(n, a) for n, a in arrays if inside(n)]
            members = [(n, m) for n, m in members if inside(n)]
        expected = list(group.attrs.get("arrays", ()))
        identity = identity_damage(url, group.attrs.asdict())
        complete = bool(group.attrs.get("complete", False))
    except Exception as exc:  # the metadata itself is damaged
        return [("<metadata>", (), f"{type(exc).__name__}: {exc}".splitlines()[0])]
    bad = [] if identity is None else [("<identity>", (), identity)]
    bad += [(name, (), "missing array") for name in expected
            if name not in {n for n, _ in arrays} and (only is None or name.startswith(only))]
    fs, path = fsspec.core.url_to_fs(url)
    bad += [(name, (), why) for name, node in members
            if (why := _own_metadata_damage(fs, f"{path.rstrip('/')}/{name}", node))]
    if complete:  # bound: every chunk's bytes against the digest of its place
        return bad + manifest.damage(url, group, arrays)
    return bad + decode_damage(url, arrays)


def decode_damage(url: str, arrays: list[tuple[str, zarr.Array]]
                  ) -> list[tuple[str, tuple[int, ...], str]]:
    """(array, chunk index, reason) of every chunk of ``arrays`` (of the store at ``url``)
    that is missing or does not decode (its checksum): what an unbound store can be checked
    for."""
    fs, path = fsspec.core.url_to_fs(url)
    bad = []
    for name, arr in arrays:
        stored = _stored_keys(fs, f"{path.rstrip('/')}/{name}")
        for index in itertools.product(*(range(n) for n in arr.cdata_shape)):
            if arr.metadata.encode_chunk_key(index) not in stored:
                bad.append((name, index, "missing chunk file"))
                continue
            try:
                arr.blocks[index]
            except Exception as exc:  # whatever the codec raises, the chunk is unusable
                bad.append((name, index, f"{type(exc).__name__}: {exc}".splitlines()[0]))
    return bad


def identity_damage(url: str, attrs: dict[str, Any]) -> str | None:
    """Why the store at ``url`` is not the one its path names (``<stage>/<model>-<key>.zarr``):
    its recorded stage or key differ (a store copied or moved under another key); None if it
    is, or if ``url`` is no such path (a replacement being written beside its store)."""
    parts = url.rstrip("/").rsplit("/", 2)
    name = parts[-1]
    if len(parts) < 3 or not name.endswith(".zarr") or "-" not in name:
        return None
    stage, key = parts[-2], name.removesuffix(".zarr").rsplit("-", 1)[1]
    if attrs.get("stage") == stage and attrs.get("key") == key:
        return None
    return (f"its attributes name stage {attrs.get('stage')!r} and key {attrs.get('key')!r}, "
            f"its path stage {stage!r} and key {key!r}: a store copied under another key")


def _own_metadata_damage(fs: Any, path: str, node: zarr.Array | zarr.Group) -> str | None:
    """Why the ``zarr.json`` of an array or subgroup at ``path`` cannot be used: unreadable, or
    not what the root's consolidated metadata says it is (None: it can)."""
    try:
        own = json.loads(fs.cat_file(f"{path}/zarr.json"))
    except Exception as exc:  # missing, truncated, emptied
        return f"its own metadata: {type(exc).__name__}: {exc}".splitlines()[0]
    recorded = json.loads(json.dumps(node.metadata.to_dict(), default=str))
    for doc in (own, recorded):  # a subgroup's copy holds its members': compared as theirs
        if isinstance(doc, dict):
            doc.pop("consolidated_metadata", None)
    if own != recorded:
        what = sorted(k for k in set(own) | set(recorded) if own.get(k) != recorded.get(k)) \
            if isinstance(own, dict) else ["its type"]
        return (f"its own metadata: {', '.join(what)} differs from the store's consolidated "
                "metadata")
    return None


def all_arrays(group: zarr.Group) -> list[tuple[str, zarr.Array]]:
    """Every array of ``group``, those of its subgroups too (by path: ``_progress/...``)."""
    return sorted((name, obj) for name, obj in group.members(max_depth=None)
                  if isinstance(obj, zarr.Array))


def _stored_keys(fs: Any, prefix: str) -> set[str]:
    """The keys below ``prefix`` (e.g. ``c/0/1``), listed once."""
    return {p[len(prefix) + 1:] for p in fs.find(prefix)}


def unusable(url: str) -> str | None:
    """Why the store at ``url`` cannot be reused (None: complete, and every chunk is the one
    bound to its place); logs what is damaged."""
    if not exists(url):
        return "no store with this key"
    attrs = read_attrs(url)
    if not attrs:
        return "a store with this key whose root metadata is damaged"
    if not attrs.get("complete"):
        return "an incomplete store with this key (a run was killed while writing it)"
    bad = verify_group(url)
    for name, index, reason in bad[:5]:
        log.warning("damaged %s%s in %s (%s): recomputing", name, list(index), url, reason)
    if not bad:
        return None
    name, index, reason = bad[0]
    where = f"{name}{list(index) if index else ''}"
    return (f"a damaged store with this key ({len(bad)} damaged: {where}: {reason}"
            f"{'; ...' if len(bad) > 1 else ''})")


def is_usable(url: str) -> bool:
    """Complete, and every chunk is the one bound to its place; logs what is damaged."""
    return unusable(url) is None


def occupied(url: str) -> bool:
    """Anything at ``url``: a store, or the debris of a run killed while creating or removing
    one (no root ``zarr.json``, so ``exists`` is False, but zarr's exclusive create refuses)."""
    fs, path = fsspec.core.url_to_fs(url)
    return fs.exists(path)


def create_group(ref: StoreRef, attrs: dict[str, Any], replace: bool) -> zarr.Group:
    """A new, empty store with its identity in the attributes.

    ``replace`` removes a store already there; otherwise one that appeared meanwhile (another
    run with the same key) makes this fail with ``FileExistsError`` / ``ContainsGroupError``."""
    if replace:
        remove(ref.url)
    group = open_group(ref.url, mode="w" if replace else "w-")
    group.attrs.update({"stage": ref.stage, "key": ref.key, "complete": False,
                        "versions": dict(package_versions()), **_plain(attrs)})
    return group


def mark_complete(url: str) -> None:
    """Consolidate the metadata, then flag the store complete (the very last write); a store
    already complete is left alone.

    Locked: consolidating reads and rewrites the root metadata, so the read-consolidate-flag
    sequence of one run must not interleave with another's (two runs of one config finish
    one transition store at about the same time); a flag once set is never cleared."""
    with store_lock(url):
        if not is_complete(url):
            _consolidate_and_flag(url)


# zarr warns that consolidated metadata is not in the v3 spec: we consolidate on purpose (one
# read opens a store). A filter for the process, not warnings.catch_warnings around the call:
# that one is not thread-safe (the robust sets' threads let the warning through)
warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning,
                        module=r"zarr\.")


def _consolidate_and_flag(url: str) -> None:
    manifest.unbind(url)  # a repaired store's former manifest (zarr would list it)
    zarr.consolidate_metadata(url, zarr_format=3)
    manifest.bind(url)
    open_group(url, mode="r+").attrs["complete"] = True


def require_complete(ref: StoreRef) -> zarr.Group:
    """Open a store for reading; refuse one that is not complete."""
    if not is_complete(ref.url):
        raise RuntimeError(f"{ref.stage} store {ref.url} is incomplete; rerun to finish it")
    return open_group(ref.url)


@dataclass(frozen=True)
class ArraySpec:
    """An array of a store: its dimensions, shape, dtype, chunks and attributes."""

    dims: list[str]
    shape: tuple[int, ...]
    dtype: Any
    chunks: tuple[int, ...] | None = None  # None: one chunk
    attrs: dict[str, Any] | None = None
    #: a coordinate over another array's dimension (``alpha_deg`` over ``alpha``), named in
    #: the ``coordinates`` attribute of the arrays it labels (CF), so xarray opens it as one
    coordinate: bool = False
    fill_value: Any = None  #: None: zarr's default for the dtype
    compressors: tuple[Any, ...] = DERIVED_CODECS


def create_arrays(group: zarr.Group, arrays: dict[str, ArraySpec]) -> None:
    """Create ``arrays`` (empty) in ``group``; a name with a ``/`` in a subgroup. Each array
    over every dimension of a non-dimension coordinate names it in its ``coordinates``
    attribute, as xarray itself writes it (a coordinate no array covers: in the group's)."""
    aux = {n: set(a.dims) for n, a in arrays.items() if a.coordinate}
    named: set[str] = set()
    for name, a in arrays.items():
        attrs = dict(a.attrs or {})
        if not a.coordinate and a.dims != [name] and "/" not in name:
            labels = [c for c, dims in aux.items() if dims <= set(a.dims)]
            if labels:
                attrs["coordinates"] = " ".join(labels)
                named.update(labels)
        arr = group.create_array(name, shape=a.shape, dtype=a.dtype,
                                 chunks=a.chunks or a.shape or None, dimension_names=a.dims,
                                 fill_value=a.fill_value, compressors=a.compressors)
        arr.attrs.update(attrs)
    if aux.keys() - named:
        group.attrs["coordinates"] = " ".join(sorted(aux.keys() - named))


@contextlib.contextmanager
def derived_store(ref: StoreRef, arrays: dict[str, ArraySpec], attrs: dict[str, Any]
                  ) -> Iterator[tuple[zarr.Group, StoreRef] | None]:
    """Create a derived store's empty arrays and yield its group and where it is, for the
    caller (or its tasks) to fill (``ref``, or a staging copy beside it: write there, never
    to ``ref.url``); on a clean exit consolidate and flag it complete. Yields None when
    another run has just completed this store (same key, same content): nothing to write.

    Locked: one writer per store at a time, so a store is only ever flagged complete by the
    run that wrote every array of it. A writer that had to wait keeps the store the other
    run has just completed (that run may be reading it); uncontended, it replaces whatever
    is there (force=true): a complete store is never removed in place but written beside
    and swapped in (:func:`swap_in`), so runs reading it meanwhile are not disturbed. An
    exception (or a kill) inside leaves the store incomplete (or the old one in place)."""
    with store_lock(ref.url) as contended:
        if contended and is_usable(ref.url):
            yield None
            return
        remove_stale_staging(ref.url)
        target = StoreRef(ref.stage, ref.key, staging_url(ref.url)) if is_complete(ref.url) \
            else ref
        group = create_group(target, {**attrs, "arrays": sorted(arrays)}, replace=True)
        create_arrays(group, arrays)
        yield group, target
        _consolidate_and_flag(target.url)  # we hold the lock (mark_complete would wait)
    swap_in(target.url, ref.url)  # takes the lock itself


def write_arrays(ref: StoreRef, coords: dict[str, tuple[list[str], Any, dict[str, Any]]],
                 arrays: dict[str, tuple[list[str], Any, dict[str, Any]]],
                 attrs: dict[str, Any]) -> None:
    """Write a small derived store in one go (name -> (dims, values, attrs)), then complete it."""
    items = {name: (dims, np.asarray(values), meta)
             for name, (dims, values, meta) in {**coords, **arrays}.items()}
    specs = {name: ArraySpec(dims, v.shape, v.dtype, attrs=meta)
             for name, (dims, v, meta) in items.items()}
    with derived_store(ref, specs, attrs) as created:
        if created is not None:
            group, _ = created
            for name, (_, values, _) in items.items():
                group[name][...] = values


