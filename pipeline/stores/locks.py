"""Locks and atomic replacement of the stores on a local file system: an ``flock`` per store
(outside it, so removing or replacing a store keeps its lock), replacements written beside the
store they replace (``.staging-``) and swapped in with one ``renameat2(RENAME_EXCHANGE)``.
Stores on other fsspec file systems are neither locked nor staged (documented)."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import glob
import os
import uuid
from collections.abc import Iterator
from typing import Any

import fsspec
from fsspec.implementations.local import LocalFileSystem

from pipeline.stores.files import remove

try:
    import fcntl
except ImportError:  # Windows: no store locks (see store_lock)
    fcntl = None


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
