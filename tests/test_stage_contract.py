"""The stage contract (pipeline.stores.derived): a toy stage of a few lines is keyed, computed,
written, reused, forced and recovered by the one driver, exactly like the pipeline's own."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
import zarr

from pipeline.run import run
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs, Status, StoreContext, ensure, stage_ref


@dataclass(frozen=True, eq=False)
class Squares:
    """A toy stage: y_i = i^2 for i < n (counts how often it computes)."""

    n: int
    calls: list[int]
    fail: bool = False

    name: ClassVar[str] = "squares"
    version: ClassVar[str] = "1"

    def inputs(self) -> Inputs:
        return Inputs(params={"n": self.n})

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
    assert status.action == "computed" and status.why == "no store with this key"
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

from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec
from pipeline.stores.derived import Inputs


class ViableActionHistogram:
    name: ClassVar[str] = "viable_action_histogram"
    version: ClassVar[str] = "1"

    def __init__(self, run, bins: int) -> None:
        self.run, self.bins = run, bins

    def inputs(self) -> Inputs:
        return Inputs({"viable": self.run.viable.ref}, {"bins": self.bins})

    def compute(self, ref) -> np.ndarray:
        n_actions = int(np.prod([a.n for a in self.run.grid.action_axes]))
        counts, _ = np.histogram(self.run.viable.viable_actions, self.bins, (0, n_actions))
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
    from pipeline.config.schema import ConfigError
    from pipeline.engine.plan import resolve_plan

    with pytest.raises(ConfigError, match="stages.bad.target: 'pipeline.stores.cache:StoreRef' "
                                          "does not keep the stage contract"):
        resolve_plan(make_cfg("model=slip", "grid=5",
                              "+stages.bad={target: 'pipeline.stores.cache:StoreRef'}"))
    with pytest.raises(ConfigError, match="stages.gone.target: cannot import"):
        resolve_plan(make_cfg("model=slip", "grid=5", "+stages.gone={target: 'nope:Nope'}"))


def test_a_transition_store_reports_its_own_time_not_the_shared_graphs():
    """Reused: the time its planning took (the shared graph of other stores is not its time);
    computed in a graph with others: that graph's time, and a why that says it is shared."""
    from pipeline.stages.transition.store import TransitionPlan
    from pipeline.stores.cache import StoreRef

    ref = StoreRef("transition", "k", "/x")
    reused = TransitionPlan(None, ref, ref.url, None, None, (), 8,
                            "complete store with this key", plan_seconds=0.2)
    st = reused.status(377.0, n_computed=2)
    assert (st.action, st.seconds, st.chunks_computed) == ("reused", 0.2, 0)
    computed = TransitionPlan(None, ref, ref.url, None, None, ((0,), (1,)), 8,
                              "no store with this key", 0.1)
    st = computed.status(30.0, n_computed=3)
    assert st.action == "computed" and st.seconds == pytest.approx(30.1)
    assert st.why.endswith("in one graph with 2 other stores, its time shared")
    assert computed.status(30.0, n_computed=1).why == "no store with this key"


@dataclass(frozen=True, eq=False)
class Sum:
    """A toy stage reading the squares' store: total = sum(y); ``also`` is opened as well
    (to show that an undeclared read is refused)."""

    squares: StoreRef
    also: StoreRef | None = None
    declare_also: bool = False

    name: ClassVar[str] = "sum"
    version: ClassVar[str] = "1"

    def inputs(self) -> Inputs:
        stores = {"squares": self.squares}
        if self.declare_also and self.also is not None:
            stores["also"] = self.also
        return Inputs(stores)

    def compute(self, ref: StoreRef) -> np.ndarray:
        if self.also is not None:
            cache.open_group(self.also.url)
        return np.array([cache.open_group(self.squares.url)["y"][...].sum()])

    def layout(self, y: np.ndarray) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        return {"total": ArraySpec(["one"], y.shape, y.dtype)}, {}

    def write(self, group: zarr.Group, ref: StoreRef, y: np.ndarray) -> None:
        group["total"][...] = y

    def read(self, ref: StoreRef) -> np.ndarray:
        return cache.open_group(ref.url)["total"][...]


def test_a_stage_may_open_only_the_stores_it_declares(at):
    """Opening a store that is not among its inputs is an error (its key would not cover
    it); declared, the same read works, and the key then covers that store too."""
    a = ensure(Squares(5, []), at)[0]
    assert a.tolist() == [0, 1, 4, 9, 16]
    squares, other = stage_ref(Squares(5, []), at), stage_ref(Squares(7, []), at)
    ensure(Squares(7, []), at)
    assert ensure(Sum(squares), at)[0].tolist() == [30]
    forced = StoreContext(at.root, at.model, force=True)  # computed, not read back
    with pytest.raises(cache.UndeclaredInput, match="stage sum opened .*squares/toy-"):
        ensure(Sum(squares, also=other), forced)
    total, status = ensure(Sum(squares, also=other, declare_also=True), at)
    assert total.tolist() == [30] and status.action == "computed"  # a key of its own
    assert stage_ref(Sum(squares, other, True), at).key != stage_ref(Sum(squares), at).key
    # outside a stage, nothing is guarded
    assert cache.open_group(other.url)["y"].shape == (7,)


def test_the_key_covers_each_input_not_covered_by_another(at):
    """A stage that reads a store and one derived from it is keyed by the derived one (whose
    key covers the other): the same key as reading the derived store alone; a store it
    reads that no other covers always enters its key."""
    squares = stage_ref(Squares(5, []), at)
    total = stage_ref(Sum(squares), at)
    assert squares.key in total.covers
    from pipeline.stores.derived import input_content

    assert input_content(Inputs({"sum": total, "squares": squares})) == {"sum": total.key}
    assert input_content(Inputs({"sum": total, "other": stage_ref(Squares(6, []), at)})) == {
        "sum": total.key, "other": stage_ref(Squares(6, []), at).key}
    with pytest.raises(ValueError, match="share the name 'n'"):
        input_content(Inputs({"n": squares}, {"n": 1}))


def test_the_stochastic_key_covers_the_robust_sets_it_reads(make_cfg, tmp_path):
    """The stochastic store keeps the share of actions in Q_R at every robust level
    (fig:measure draws it): two runs that differ only in the robust levels get two stores
    (one key had served both, and the second run drew the first one's levels)."""
    from pipeline.api import open_store

    base = ("model=nslip", "grid=31", "stochastic.enabled=true", "stochastic.levels=[2.5,5]",
            "robust.modes=[invariant]")
    first = run(make_cfg(*base, "robust.eta_deg=[2.5,5]"), out_dir=tmp_path / "a")
    second = run(make_cfg(*base, "robust.eta_deg=[7.5,10]"), out_dir=tmp_path / "b")
    a, b = first["stores"]["stochastic"], second["stores"]["stochastic"]
    assert a != b and second["stages"]["stochastic"]["action"] == "computed"
    assert open_store(a).attrs["robust_levels"] == ["invariant 2.5", "invariant 5.0"]
    assert open_store(b).attrs["robust_levels"] == ["invariant 7.5", "invariant 10.0"]
    # the noise levels of the chain are the same: only what reads the robust sets differs
    np.testing.assert_array_equal(open_store(a).expected_steps, open_store(b).expected_steps)
    again = run(make_cfg(*base, "robust.eta_deg=[2.5,5]"), out_dir=tmp_path / "c")
    assert again["stores"]["stochastic"] == a
    assert again["stages"]["stochastic"]["action"] == "reused"


def test_a_built_in_stage_is_its_folder_and_one_registry_line():
    """The stochastic stage lives in pipeline/stages/stochastic/ (store, report
    section, figures, config, entry): no module of the pipeline outside that folder imports
    it (its Results.chain and Results.expected_steps come through its entry's ``methods``), and
    the registry names it once. Every registered stage keeps the ModelStage protocol."""
    import re
    from pathlib import Path

    from pipeline.config import registry

    root = Path(__file__).resolve().parents[1] / "pipeline"
    folder = root / "stages" / "stochastic"
    importing = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                       if folder not in p.parents
                       and re.search(r"stages\.stochastic|stages import stochastic",
                                     p.read_text()))
    assert importing == ["config/registry.py"], importing
    assert registry.STAGES.count("pipeline.stages.stochastic") == 1
    members = ("name", "background", "sweeps", "methods", "applies", "check", "run", "section",
               "stores", "markdown", "figures")
    for stage in registry.stages():
        missing = [m for m in members if not hasattr(stage, m)]
        assert not missing, f"{stage.name}: {missing}"
    assert set(registry.configs()) == {s.name for s in registry.stages()}
    assert all(hasattr(schema(), "enabled") for schema in registry.configs().values())


def test_the_bifurcation_and_the_operating_point_are_cached_and_can_be_switched_off(
        make_cfg, tmp_path):
    """Both were computed on every run, uncached and without a switch: now a rerun reuses
    their stores, and ``<stage>.enabled=false`` leaves them out."""
    slip = ("model=slip", "grid=31", "robust.eta=[2.5]", "figures.dpi=20")
    first = run(make_cfg(*slip), out_dir=tmp_path / "a")
    assert first["stages"]["bifurcation"]["action"] == "computed"
    again = run(make_cfg(*slip), out_dir=tmp_path / "b")
    assert again["stages"]["bifurcation"]["action"] == "reused"
    assert again["bifurcation"] == first["bifurcation"] and first["bifurcation"]["fixed_points"]
    off = run(make_cfg(*slip, "bifurcation.enabled=false"), out_dir=tmp_path / "c")
    assert "bifurcation" not in off["stages"] and "bifurcation" not in off
    assert not (tmp_path / "c" / "fig_bifurcation.png").exists()
    mono = ("model=monoped", "grid=4", "figures.dpi=20")
    first = run(make_cfg(*mono), out_dir=tmp_path / "m1")
    again = run(make_cfg(*mono), out_dir=tmp_path / "m2")
    assert first["stages"]["operating_point"]["action"] == "computed"
    assert again["stages"]["operating_point"]["action"] == "reused"
    assert again["operating_point"] == first["operating_point"]
    off = run(make_cfg(*mono, "operating_point.enabled=false"), out_dir=tmp_path / "m3")
    assert "operating_point" not in off and not (tmp_path / "m3" / "fig_monokernel.png").exists()
