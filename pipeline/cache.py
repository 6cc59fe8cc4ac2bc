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
import ctypes
import errno
import functools
import glob
import hashlib
import importlib.metadata
import itertools
import json
import logging
import os
import shutil
import threading
import uuid
import warnings
from collections.abc import Iterable, Iterator
from contextvars import ContextVar
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any

import fsspec
import numpy as np
import zarr
from fsspec.implementations.local import LocalFileSystem
from zarr.codecs import Crc32cCodec, ZstdCodec

try:
    import fcntl
except ImportError:  # Windows: no store locks (see store_lock)
    fcntl = None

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


def verify_group(url: str) -> list[tuple[str, tuple[int, ...], str]]:
    """(array, chunk index, reason) of everything damaged in the store at ``url``: undecodable
    metadata, an array it lists but lacks (index ``()``), a missing chunk file, a checksum
    mismatch (bit flip) or a truncated chunk."""
    try:
        group = open_group(url)
        arrays = all_arrays(group)
        expected = list(group.attrs.get("arrays", ()))
    except Exception as exc:  # the metadata itself is damaged
        return [("<metadata>", (), f"{type(exc).__name__}: {exc}".splitlines()[0])]
    bad = [(name, (), "missing array") for name in expected
           if name not in {n for n, _ in arrays}]
    fs, path = fsspec.core.url_to_fs(url)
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


def all_arrays(group: zarr.Group) -> list[tuple[str, zarr.Array]]:
    """Every array of ``group``, those of its subgroups too (by path: ``_progress/...``)."""
    return sorted((name, obj) for name, obj in group.members(max_depth=None)
                  if isinstance(obj, zarr.Array))


def _stored_keys(fs: Any, prefix: str) -> set[str]:
    """The keys below ``prefix`` (e.g. ``c/0/1``), listed once."""
    return {p[len(prefix) + 1:] for p in fs.find(prefix)}


def is_usable(url: str) -> bool:
    """Complete, and every chunk reads back (checksums verified); logs what is corrupt."""
    if not is_complete(url):
        return False
    bad = verify_group(url)
    for name, index, reason in bad[:5]:
        log.warning("corrupt chunk %s%s in %s (%s): recomputing", name, list(index), url,
                    reason)
    return not bad


def remove(url: str) -> None:
    fs, path = fsspec.core.url_to_fs(url)
    if fs.exists(f"{path}/zarr.json"):
        # the root metadata first: a removal killed midway leaves no store at all (exists() is
        # False), never a complete: true over a half-deleted tree whose missing chunks read
        # back as fill values (force=true replacing a complete store)
        fs.rm(f"{path}/zarr.json")
    if fs.exists(path):
        fs.rm(path, recursive=True)


def occupied(url: str) -> bool:
    """Anything at ``url``: a store, or the debris of a run killed while creating or removing
    one (no root ``zarr.json``, so ``exists`` is False, but zarr's exclusive create refuses)."""
    fs, path = fsspec.core.url_to_fs(url)
    return fs.exists(path)


def _lock_file(url: str) -> str | None:
    """The lock file of the store at ``url`` (None where stores are not locked)."""
    fs, path = fsspec.core.url_to_fs(url)
    if fcntl is None or not isinstance(fs, LocalFileSystem):
        return None
    stage_dir, name = os.path.split(os.path.normpath(path))
    root, stage = os.path.split(stage_dir)
    lock_dir = os.path.join(root, ".locks")
    os.makedirs(lock_dir, exist_ok=True)
    return os.path.join(lock_dir, f"{stage}-{name}.lock")


@contextlib.contextmanager
def store_lock(url: str) -> Iterator[bool]:
    """Hold an exclusive lock on the store at ``url`` against other processes on this machine;
    yields whether another process held it when asked (it was just working on this store).

    An ``flock`` on ``<root>/.locks/<stage>-<name>.lock`` (outside the store: removing or
    replacing the store keeps the lock; the kernel releases it when its holder dies, so a
    killed run never leaves a stale lock). Only stores on the local file system are locked;
    on other fsspec file systems this is a no-op (no cross-process lock there)."""
    lock = _lock_file(url)
    if lock is None:
        yield False
        return
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            contended = False
        except BlockingIOError:
            fcntl.flock(fd, fcntl.LOCK_EX)
            contended = True
        yield contended
    finally:
        os.close(fd)  # releases the lock


STAGING = ".staging-"  #: a replacement being written beside the store it replaces
_staging_locks: dict[str, int] = {}  # staging URL -> the fd whose flock marks it as in use


def staging_url(url: str) -> str:
    """Where to write a replacement for the complete store at ``url`` (force=true, or a
    damaged store) without touching it while other runs may be reading it: a fresh location
    beside it, held by this process until :func:`swap_in`. ``url`` itself where stores cannot
    be renamed atomically (object stores: rewritten in place, as documented). Its callers
    have removed stale staging copies first (:func:`remove_stale_staging`, under the lock)."""
    if _lock_file(url) is None:
        return url
    staging = f"{url}{STAGING}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    fd = os.open(_in_use_file(staging), os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)  # fresh file: never contended
    _staging_locks[staging] = fd
    return staging


def remove_stale_staging(url: str) -> None:
    """Remove the replacements of ``url`` that a killed run left (their lock is free)."""
    if _lock_file(url) is None:
        return
    for staging in glob.glob(f"{glob.escape(url)}{STAGING}*"):
        lock = _in_use_file(staging)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # its run is alive and still writing it
            os.close(fd)
            continue
        remove(staging)
        os.close(fd)
        for stale in (lock, _lock_file(staging)):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(stale)


def swap_in(staging: str, url: str) -> None:
    """Put the complete store at ``staging`` at ``url`` in one atomic exchange, then remove
    what was there: a run reading ``url`` meanwhile reads the old store or the new one,
    whole, never a gap (the content is the same: the key is). Locked against other writers
    of ``url``. No-op when ``staging`` is ``url`` (no staging on this file system)."""
    if staging == url:
        return
    with store_lock(url):
        if not _exchange(staging, url):  # nothing at url yet
            os.rename(staging, url)
    remove(staging)  # the old store, now at the staging path
    fd = _staging_locks.pop(staging)
    os.close(fd)
    for lock in (_in_use_file(staging), _lock_file(staging)):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)


def _in_use_file(staging: str) -> str:
    """The file whose flock marks a staging copy as being written (not its store lock,
    which its own writer takes too, e.g. to mark it complete)."""
    return f"{_lock_file(staging)}.in-use"


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _exchange(a: str, b: str) -> bool:
    """Atomically exchange the directories ``a`` and ``b``; False if ``b`` does not exist.

    ``renameat2(RENAME_EXCHANGE)`` (Linux >= 3.15); where it is missing, ``b`` is renamed
    away and ``a`` renamed in its place (a gap of two renames)."""
    if not os.path.exists(b):
        return False
    renameat2 = getattr(_libc(), "renameat2", None)
    if renameat2 is not None:
        if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b),
                     _RENAME_EXCHANGE) == 0:
            return True
        err = ctypes.get_errno()
        if err == errno.ENOENT:
            return False
        if err not in (errno.EINVAL, errno.ENOSYS):  # EINVAL: the file system cannot
            raise OSError(err, os.strerror(err), b)
    aside = f"{a}.old"
    os.rename(b, aside)
    os.rename(a, b)
    os.rename(aside, a)
    return True


@functools.cache
def _libc() -> Any:
    return ctypes.CDLL(None, use_errno=True)


def free_bytes(root: str) -> int | None:
    """Free space on the file system of a local store root (None: not local, or unknown)."""
    fs, path = fsspec.core.url_to_fs(root)
    if not isinstance(fs, LocalFileSystem):
        return None
    path = os.path.abspath(path)
    while not os.path.exists(path) and os.path.dirname(path) != path:
        path = os.path.dirname(path)  # the root may not exist yet
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


class DiskFull(OSError):
    """No space left: says where, how much the store root has free and what the run needs."""

    def __init__(self, exc: OSError, root: str, needed: int) -> None:
        free = free_bytes(root)
        have = f"{_size(free)} free" if free is not None else "free space unknown"
        super().__init__(errno.ENOSPC, (
            f"no space left on the device ({exc.filename or 'a worker'}): store.root={root} "
            f"has {have}, this run's stores take up to {_size(needed)} uncompressed; free "
            "space or point store.root elsewhere, then rerun to resume"))


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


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
    zarr.consolidate_metadata(url, zarr_format=3)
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


STORE_PROBE_TIMEOUT_S = 5.0  # a store root that does not answer the write probe in this time


def probe_writable(root: str, timeout: float = STORE_PROBE_TIMEOUT_S) -> str | None:
    """Why ``root`` (a local path or fsspec URL) cannot hold stores, or None if a marker file
    can be written and removed there within ``timeout`` seconds."""
    failure: list[Exception | None] = []

    def probe() -> None:
        try:
            import fsspec

            fs, path = fsspec.core.url_to_fs(root)
            fs.makedirs(path, exist_ok=True)
            marker = f"{path.rstrip('/')}/.write-probe-{uuid.uuid4().hex}"
            fs.pipe_file(marker, b"")
            fs.rm_file(marker)
            failure.append(None)
        except Exception as exc:  # any failure to write is the same answer for the user
            failure.append(exc)

    # in a daemon thread: an endpoint that never answers holds neither the run nor its exit
    worker = threading.Thread(target=probe, name="store-root-probe", daemon=True)
    worker.start()
    worker.join(timeout)
    if not failure:
        return f"no answer within {timeout:g} s: is the endpoint reachable?"
    exc = failure[0]
    return None if exc is None else f"{type(exc).__name__}: {exc}"


def write_checked(url: str, data: bytes) -> None:
    """Write a file of the cache whole, with its SHA-256 beside it (``<url>.sha256``): each is
    written to a unique partial name and renamed, the digest last, so a file without a
    matching digest is never taken for a finished one."""
    fs, path = fsspec.core.url_to_fs(url)
    fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
    for target, blob in ((path, data), (f"{path}.sha256",
                                        hashlib.sha256(data).hexdigest().encode())):
        partial = f"{target}.{uuid.uuid4().hex}.partial"  # unique: concurrent runs may write it
        try:
            fs.pipe_file(partial, blob)
            fs.mv(partial, target)
        except BaseException:  # a full disk, a kill: leave no debris
            with contextlib.suppress(Exception):
                fs.rm_file(partial)
            raise


def read_checked(url: str) -> bytes | None:
    """The file at ``url`` if it is there whole (its SHA-256 matches the digest beside it),
    else None: missing, killed while written, truncated or altered."""
    data, why = _checked(url)
    if why is not None and why != "missing":
        log.warning("cached file %s: %s; recomputing it", url, why)
    return data


def file_damage(url: str) -> str | None:
    """Why the checked file at ``url`` cannot be used ("missing", a damaged or absent
    digest), or None if it is whole."""
    return _checked(url)[1]


def _checked(url: str) -> tuple[bytes | None, str | None]:
    """The file's bytes if whole (read once), else None and why not."""
    fs, path = fsspec.core.url_to_fs(url)
    if not fs.exists(path):
        return None, "missing"
    if not fs.exists(f"{path}.sha256"):
        return None, "no digest beside it (killed while written, or written by an older version)"
    data = fs.cat_file(path)
    if hashlib.sha256(data).hexdigest().encode() != fs.cat_file(f"{path}.sha256").strip():
        return None, (f"its SHA-256 does not match its digest ({len(data)} bytes: truncated or "
                      "altered)")
    return data, None
