"""The stage contract (pipeline.derived): a toy stage of a few lines is keyed, computed,
written, reused, forced and recovered by the one driver, exactly like the pipeline's own."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
import zarr

from pipeline import cache
from pipeline.cache import ArraySpec, StoreRef
from pipeline.derived import Status, StoreContext, ensure, stage_ref


@dataclass(frozen=True, eq=False)
class Squares:
    """A toy stage: y_i = i^2 for i < n (counts how often it computes)."""

    n: int
    calls: list[int]
    fail: bool = False

    name: ClassVar[str] = "squares"
    version: ClassVar[str] = "1"

    def content(self) -> dict[str, Any]:
        return {"n": self.n}

    def compute(self, ref: StoreRef) -> np.ndarray:
        self.calls.append(1)
        return np.arange(self.n) ** 2

    def layout(self, y: np.ndarray) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        return {"y": ArraySpec(["i"], y.shape, y.dtype, chunks=(4,))}, {"total": int(y.sum())}

    def write(self, group: zarr.Group, ref: StoreRef, y: np.ndarray) -> None:
        group["y"][:4] = y[:4]
        if self.fail:
            raise RuntimeError("killed mid-write")
        group["y"][4:] = y[4:]

    def read(self, ref: StoreRef) -> np.ndarray:
        return cache.open_group(ref.url)["y"][...]


@pytest.fixture
def at(tmp_path) -> StoreContext:
    return StoreContext(str(tmp_path / "cache"), "toy")


def test_a_toy_stage_is_computed_once_then_reused(at):
    calls: list[int] = []
    y, status = ensure(Squares(10, calls), at)
    assert status.action == "computed" and status.why == "no complete store with this key"
    assert y.tolist() == [i * i for i in range(10)]
    again, status = ensure(Squares(10, calls), at)
    assert status.action == "reused" and len(calls) == 1
    assert again.tolist() == y.tolist()
    ref = stage_ref(Squares(10, calls), at)
    assert ref.url.startswith(f"{at.root}/squares/toy-") and ref.url.endswith(".zarr")
    attrs = cache.read_attrs(ref.url)
    assert attrs["complete"] is True and attrs["model"] == "toy" and attrs["key"] == ref.key
    assert attrs["total"] == 285 and attrs["stage"] == "squares"


def test_the_key_covers_content_and_version_only(at, monkeypatch):
    calls: list[int] = []
    a, b = stage_ref(Squares(10, calls), at), stage_ref(Squares(11, calls), at)
    assert a.key != b.key
    assert stage_ref(Squares(10, [], fail=True), at).key == a.key  # not a content field
    monkeypatch.setattr(Squares, "version", "2")
    assert stage_ref(Squares(10, calls), at).key != a.key


def test_force_recomputes_a_complete_store(at):
    calls: list[int] = []
    ensure(Squares(6, calls), at)
    _, status = ensure(Squares(6, calls), StoreContext(at.root, at.model, force=True))
    assert status.action == "computed" and status.why == "force=true" and len(calls) == 2


def test_a_write_killed_midway_leaves_no_store_that_is_reused(at):
    calls: list[int] = []
    with pytest.raises(RuntimeError, match="killed"):
        ensure(Squares(10, calls, fail=True), at)
    assert not cache.is_complete(stage_ref(Squares(10, calls), at).url)
    y, status = ensure(Squares(10, calls), at)
    assert status.action == "computed" and y[-1] == 81


def test_a_corrupt_chunk_is_recomputed(at):
    calls: list[int] = []
    ensure(Squares(10, calls), at)
    url = stage_ref(Squares(10, calls), at).url
    chunk = os.path.join(url, "y", "c", "1")
    with open(chunk, "r+b") as f:  # flip one byte: its checksum no longer matches
        data = bytearray(f.read())
        data[len(data) // 2] ^= 0xFF
        f.seek(0)
        f.write(data)
    y, status = ensure(Squares(10, calls), at)
    assert status.action == "computed" and len(calls) == 2
    assert y.tolist() == ensure(Squares(10, calls), at)[0].tolist()


def test_status_reports_only_what_is_set():
    s = Status("computed", "why", 1.5)
    assert s.as_dict() == {"action": "computed", "why": "why", "seconds": 1.5}
    t = Status("reused", "cached", 0.1, chunks_computed=0, chunks_total=4, files=("a.png",))
    assert t.as_dict() == {"action": "reused", "why": "cached", "seconds": 0.1,
                           "chunks_computed": 0, "chunks_total": 4, "files": ["a.png"]}
