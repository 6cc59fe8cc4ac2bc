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
from pipeline.run import run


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


#: a stage of one's own: per model, how many states have how many viable actions
STAGE_MODULE = '''
from typing import Any, ClassVar

import numpy as np

from pipeline import cache
from pipeline.cache import ArraySpec


class ViableActionHistogram:
    name: ClassVar[str] = "viable_action_histogram"
    version: ClassVar[str] = "1"

    def __init__(self, inputs, bins: int) -> None:
        self.inputs, self.bins = inputs, bins

    def content(self) -> dict[str, Any]:
        return {"viable": self.inputs.viable.ref.key, "bins": self.bins}

    def compute(self, ref) -> np.ndarray:
        n_actions = int(np.prod([a.n for a in self.inputs.grid.action_axes]))
        counts, _ = np.histogram(self.inputs.viable.viable_actions, self.bins, (0, n_actions))
        return counts

    def layout(self, counts):
        return {"counts": ArraySpec(["bin"], counts.shape, counts.dtype)}, {"bins": self.bins}

    def write(self, group, ref, counts) -> None:
        group["counts"][...] = counts

    def read(self, ref) -> np.ndarray:
        return cache.open_group(ref.url)["counts"][...]

    def summary(self, counts) -> dict[str, Any]:
        return {"states_per_bin": counts.tolist()}
'''

STAGE_YAML = """# @package stages.hist
target: toy_stage_module:ViableActionHistogram
bins: 4
"""


def test_a_stage_of_ones_own_runs_per_model_and_is_cached(make_cfg, tmp_path, monkeypatch):
    """One module and one YAML (config group ``stages``) outside the repository: the stage
    runs for the model, reports its section and status, and is reused by the next run."""
    home = tmp_path / "mine"
    (home / "conf" / "stages").mkdir(parents=True)
    (home / "toy_stage_module.py").write_text(STAGE_MODULE)
    (home / "conf" / "stages" / "hist.yaml").write_text(STAGE_YAML)
    monkeypatch.syspath_prepend(str(home))
    cfg = make_cfg("model=slip", "grid=21", "robust.eta_deg=[0.0]", "+stages=hist",
                   f"hydra.searchpath=[file://{home / 'conf'}]")
    rep = run(cfg, out_dir=tmp_path / "run")
    assert rep["stages"]["hist"]["action"] == "computed"
    bins = rep["stage_results"]["hist"]["states_per_bin"]
    assert sum(bins) == rep["counts"]["S"] == 21
    viable_actions = zarr.open_group(rep["stores"]["viable"], mode="r")["viable_actions"][...]
    assert bins == np.histogram(viable_actions, 4, (0, 21))[0].tolist()
    assert bins[0] >= rep["counts"]["S"] - rep["counts"]["S_V"]  # no viable action: bin 0
    stored = list((tmp_path / "cache" / "viable_action_histogram").glob("slip-*.zarr"))
    assert len(stored) == 1 and cache.is_complete(str(stored[0]))
    again = run(cfg, out_dir=tmp_path / "again")
    assert again["stages"]["hist"]["action"] == "reused"
    assert again["stage_results"] == rep["stage_results"]


def test_a_stage_that_breaks_the_contract_is_refused_before_running(make_cfg):
    from pipeline.plan import resolve_plan
    from pipeline.schema import ConfigError

    with pytest.raises(ConfigError, match="stages.bad.target: 'pipeline.cache:StoreRef' does "
                                          "not keep the stage contract"):
        resolve_plan(make_cfg("model=slip", "grid=5",
                              "+stages.bad={target: 'pipeline.cache:StoreRef'}"))
    with pytest.raises(ConfigError, match="stages.gone.target: cannot import"):
        resolve_plan(make_cfg("model=slip", "grid=5", "+stages.gone={target: 'nope:Nope'}"))


def test_a_transition_store_reports_its_own_time_not_the_shared_graphs():
    """Reused: the time its planning took (the shared graph of other stores is not its time);
    computed in a graph with others: that graph's time, and a why that says it is shared."""
    from pipeline.cache import StoreRef
    from pipeline.transition_store import TransitionPlan

    ref = StoreRef("transition", "k", "/x")
    reused = TransitionPlan(ref, None, (), 8, "complete store with this key", plan_seconds=0.2)
    st = reused.status(377.0, n_computed=2)
    assert (st.action, st.seconds, st.chunks_computed) == ("reused", 0.2, 0)
    computed = TransitionPlan(ref, None, ((0,), (1,)), 8, "no store with this key", 0.1)
    st = computed.status(30.0, n_computed=3)
    assert st.action == "computed" and st.seconds == pytest.approx(30.1)
    assert st.why.endswith("in one graph with 2 other stores, its time shared")
    assert computed.status(30.0, n_computed=1).why == "no store with this key"
