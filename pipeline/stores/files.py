"""The cache's files below the Zarr layer: removing a store (root metadata first), the free
space of a store root and the error a full disk gives, the write probe of a root, and
checksummed files (a SHA-256 beside each: a file without a matching digest is never read)."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import shutil
import threading
import uuid

import fsspec
from fsspec.implementations.local import LocalFileSystem

log = logging.getLogger(__name__)


def remove(url: str) -> None:
    fs, path = fsspec.core.url_to_fs(url)
    if fs.exists(f"{path}/zarr.json"):
        # the root metadata first: a removal killed midway leaves no store at all (exists() is
        # False), never a complete: true over a half-deleted tree whose missing chunks read
        # back as fill values (force=true replacing a complete store)
        fs.rm(f"{path}/zarr.json")
    if fs.exists(path):
        fs.rm(path, recursive=True)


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
        have = f"{size_text(free)} free" if free is not None else "free space unknown"
        super().__init__(errno.ENOSPC, (
            f"no space left on the device ({exc.filename or 'a worker'}): store.root={root} "
            f"has {have}, this run's stores take up to {size_text(needed)} uncompressed; free "
            "space or point store.root elsewhere, then rerun to resume"))


def size_text(n: float) -> str:
    """Bytes for a person: 512 B, 3.1 MiB, 29.8 GiB."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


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


def bound_digest(url: str, data: bytes) -> bytes:
    """SHA-256 of the file's name (its key) and its bytes, hex: a whole file copied under
    another key, its digest with it, does not match its new name."""
    name = url.rstrip("/").rsplit("/", 1)[-1]
    return hashlib.sha256(name.encode() + b"\0" + data).hexdigest().encode()


def write_checked(url: str, data: bytes) -> None:
    """Write a file of the cache whole, with its digest beside it (``<url>.sha256``,
    :func:`bound_digest`): each is written to a unique partial name and renamed, the digest
    last, so a file without a matching digest is never taken for a finished one."""
    fs, path = fsspec.core.url_to_fs(url)
    fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
    for target, blob in ((path, data), (f"{path}.sha256", bound_digest(path, data))):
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
        return None, ("missing (its digest is there: deleted)" if fs.exists(f"{path}.sha256")
                      else "missing")
    if not fs.exists(f"{path}.sha256"):
        return None, "no digest beside it (killed while written, or written by an older version)"
    data = fs.cat_file(path)
    if bound_digest(path, data) != fs.cat_file(f"{path}.sha256").strip():
        return None, (f"its SHA-256 does not match its digest ({len(data)} bytes: truncated, "
                      "altered, or copied from another key)")
    return data, None
