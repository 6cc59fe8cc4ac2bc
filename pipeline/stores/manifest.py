"""Every chunk bound to its place: the manifest of a complete store.

When a store is completed, :func:`bind` records in ``manifest.json`` at its root, for every
chunk c of every array a, the digest d(a, c) = BLAKE2b-64(key ‖ a ‖ c ‖ the chunk's stored
bytes), and one digest of the store's metadata (every node's own ``zarr.json`` and the
root's, the completion flag left out). :func:`damage` lists what no longer matches: a chunk
moved, swapped with another, copied from another array or store, or changed in any way, a
store copied under another key (its key is in every digest), an edited attribute or array
metadata. It reads each chunk's bytes once and never decodes them.

Binding checks each chunk's crc32c (the last codec of every array of the cache) on the bytes
it digests: a chunk damaged before its store is complete is never bound.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import fsspec
import google_crc32c
import numpy as np
import zarr

MANIFEST = "manifest.json"
FORMAT = 1
#: chunks read per batch (bounded memory), by this many threads (object stores: concurrent)
_BATCH = 64
_THREADS = 8


class BindError(RuntimeError):
    """A chunk of a store being completed fails its checksum: the store cannot be bound."""


def chunk_digest(key: str, array: str, chunk_key: str, data: bytes) -> str:
    """d = BLAKE2b-64(key ‖ array ‖ chunk key ‖ bytes), hex."""
    h = hashlib.blake2b(f"{key}\0{array}\0{chunk_key}\0".encode(), digest_size=8)
    h.update(data)
    return h.hexdigest()


def _canonical(doc: Any) -> bytes:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str).encode()


def metadata_digest(fs: Any, path: str, members: list[str]) -> str:
    """BLAKE2b-64 of every node's own ``zarr.json`` (the root's without ``complete``)."""
    h = hashlib.blake2b(digest_size=8)
    for name in ["", *sorted(members)]:
        doc = json.loads(fs.cat_file(f"{path}/{name}/zarr.json" if name else
                                     f"{path}/zarr.json"))
        if not name:
            doc.get("attributes", {}).pop("complete", None)
        h.update(name.encode() + b"\0" + _canonical(doc) + b"\0")
    return h.hexdigest()


def _chunk_keys(arr: zarr.Array) -> list[tuple[tuple[int, ...], str]]:
    return [(index, arr.metadata.encode_chunk_key(index))
            for index in itertools.product(*(range(n) for n in arr.cdata_shape))]


def _read(fs: Any, paths: list[str]) -> Iterator[tuple[str, bytes | None]]:
    """(path, its bytes or None: missing or unreadable), a batch at a time (bounded memory);
    each file read by name (no glob: a store root may hold ``[``, ``*``, ``?``)."""
    def one(path: str) -> bytes | None:
        try:
            return fs.cat_file(path)
        except Exception:
            return None

    with ThreadPoolExecutor(_THREADS) as pool:
        for start in range(0, len(paths), _BATCH):
            batch = paths[start:start + _BATCH]
            yield from zip(batch, pool.map(one, batch), strict=True)


def file_digests(url: str, key: str, files: list[tuple[str, str]]) -> list[str]:
    """The digest of each (array, chunk key) file of the store at ``url`` under ``key``
    ("" where the file is missing)."""
    fs, path = fsspec.core.url_to_fs(url)
    path = path.rstrip("/")
    got = _read(fs, [f"{path}/{name}/{k}" for name, k in files])
    return ["" if data is None else chunk_digest(key, name, k, data)
            for (name, k), (_, data) in zip(files, got, strict=True)]


def _crc_holds(data: bytes) -> bool:
    """The chunk's crc32c (its last 4 bytes, little endian) matches the rest."""
    return len(data) >= 4 and np.uint32(google_crc32c.value(data[:-4])).tobytes() == data[-4:]


def bind(url: str) -> None:
    """Write the manifest of the store at ``url`` (consolidated, about to be flagged complete)."""
    fs, path = fsspec.core.url_to_fs(url)
    path = path.rstrip("/")
    group = zarr.open_group(url, mode="r", zarr_format=3)
    key = str(group.attrs["key"])
    members = sorted(name for name, _ in group.members(max_depth=None))
    chunks: dict[str, dict[str, str]] = {}
    for name, arr in sorted(group.members(max_depth=None)):
        if not isinstance(arr, zarr.Array):
            continue
        keys = _chunk_keys(arr)
        got = _read(fs, [f"{path}/{name}/{k}" for _, k in keys])
        digests = {}
        for (index, k), (_, data) in zip(keys, got, strict=True):
            if data is None or not _crc_holds(data):
                raise BindError(f"{url}: chunk {list(index)} of {name} is missing or fails "
                                "its checksum; the store cannot be completed")
            digests[k] = chunk_digest(key, name, k, data)
        chunks[name] = digests
    doc = {"format": FORMAT, "key": key, "metadata": metadata_digest(fs, path, members),
           "chunks": chunks}
    fs.pipe_file(f"{path}/{MANIFEST}", _canonical(doc))


def unbind(url: str) -> None:
    """Remove the manifest of the store at ``url`` (if any): it is about to be bound again."""
    fs, path = fsspec.core.url_to_fs(url)
    if fs.exists(f"{path.rstrip('/')}/{MANIFEST}"):
        fs.rm_file(f"{path.rstrip('/')}/{MANIFEST}")


def damage(url: str, group: zarr.Group, arrays: list[tuple[str, zarr.Array]]
           ) -> list[tuple[str, tuple[int, ...], str]]:
    """(array, chunk index, reason) of everything in the complete store at ``url`` (opened:
    ``group``; its chunks checked: those of ``arrays``) that is not what its manifest bound."""
    fs, path = fsspec.core.url_to_fs(url)
    path = path.rstrip("/")
    try:
        doc = json.loads(fs.cat_file(f"{path}/{MANIFEST}"))
        bound, key = doc["chunks"], str(doc["key"])
        meta = doc["metadata"]
    except Exception as exc:  # missing, truncated, edited beyond reading
        why = ("missing: deleted, or the store was written before chunks were bound to "
               "their places" if isinstance(exc, FileNotFoundError)
               else f"unreadable ({type(exc).__name__})")
        return [("<manifest>", (), f"{why}; its chunks cannot be checked against their "
                 "places")]
    bad: list[tuple[str, tuple[int, ...], str]] = []
    if key != str(group.attrs.get("key")):
        bad.append(("<manifest>", (), f"bound under key {key!r}, the store's is "
                    f"{group.attrs.get('key')!r}"))
    all_members = sorted(name for name, _ in group.members(max_depth=None))
    try:
        if metadata_digest(fs, path, all_members) != meta:
            bad.append(("<metadata>", (), "changed since the store was completed (an "
                        "attribute or an array's metadata)"))
    except Exception as exc:
        bad.append(("<metadata>", (), f"{type(exc).__name__}: {exc}".splitlines()[0]))
    for name, arr in arrays:
        if name not in bound:
            bad.append((name, (), "an array the store's manifest does not bind"))
            continue
        keys = _chunk_keys(arr)
        got = _read(fs, [f"{path}/{name}/{k}" for _, k in keys])
        for (index, k), (_, data) in zip(keys, got, strict=True):
            if data is None:
                bad.append((name, index, "missing chunk file"))
            elif bound[name].get(k) != chunk_digest(key, name, k, data):
                bad.append((name, index, "not the chunk bound to this place (changed, moved, "
                            "or copied from another chunk, array or store)"))
    return bad
