"""Cache keys (docs/user-guide.md, 'Outputs'): a store's key is a hash of exactly what
determines its content.

Property tests: a parameter that affects a stage changes that stage's key and every key
downstream of it, and no other; a setting that does not affect content (figure style, the
cluster, progress, force, paths, chunking) changes no store key. Keys are computed from
composed configs only: nothing is simulated and no store is written.

Composing with Hydra takes ~0.2 s, too slow for hundreds of examples, so the properties apply
their overrides to a composed base config the way Hydra does (parse the override, then
``OmegaConf.update(cfg, key, value, merge=True)`` on the typed config: the schema coerces
values exactly as in a real composition), and restore it afterwards;
``test_fast_overrides_match_composition`` checks that this gives the same keys as composing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from hypothesis import example, given, settings
from hypothesis import strategies as st
from omegaconf import Container, DictConfig, OmegaConf

from models import monoped, nslip, slip
from pipeline.algorithms.grid import Grid
from pipeline.config.schema import register
from pipeline.engine.plan import resolve_plan
from pipeline.experiments import optimize
from pipeline.figures import cache as figure_cache
from pipeline.stages.bifurcation import algorithm as bifurcation
from pipeline.stages.operating_point import figure as kernel_figure
from pipeline.stages.operating_point.config import applies_to
from pipeline.stages.robust import store as robust_store
from pipeline.stages.robust.store import robust_ref, threshold_ref
from pipeline.stages.transition import store as transition_store
from pipeline.stages.transition.store import transition_ref
from pipeline.stages.viable import store as viable_store
from pipeline.stages.viable.store import viable_ref
from pipeline.stores import cache
from tests.conftest import model_version

CONF = Path(__file__).resolve().parents[1] / "conf"
MODULES = {"slip": slip, "nslip": nslip, "monoped": monoped}
BASE = {  # small grids (nothing is computed); the monoped with its optimization enabled
    "slip": ("model=slip", "grid=20"),
    "nslip": ("model=nslip", "grid=20"),
    "monoped": ("model=monoped", "grid=8", "pso.enabled=true", "pso.grid=6"),
}
# examples per property (x3 models where parametrized); no example database in the repo
PROPERTY = settings(max_examples=15, deadline=None, database=None)
PROPERTY_MORE = settings(PROPERTY, max_examples=20)

register()


# ---------------------------------------------------------------------------------------------
# configs and keys


def compose_cfg(root: Path, *overrides: str, hydra_config: bool = False) -> DictConfig:
    """A real Hydra composition of conf/config.yaml (store under ``root``)."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"store.root={root}", *overrides],
                       return_hydra_config=hydra_config)


_PARSER = OverridesParser.create()


@contextlib.contextmanager
def overridden(cfg: DictConfig, *overrides: str) -> Iterator[DictConfig]:
    """``cfg`` with value overrides applied as Hydra applies them (not group overrides), and
    restored afterwards (a deep copy per example would cost more than the keys)."""
    parsed = _PARSER.parse_overrides(list(overrides))
    saved = []
    for o in parsed:
        old = OmegaConf.select(cfg, o.key_or_group, throw_on_missing=True)
        saved.append((o.key_or_group, OmegaConf.to_container(old)
                      if isinstance(old, Container) else old))
    try:
        for o in parsed:
            OmegaConf.update(cfg, o.key_or_group, o.value(), merge=True)
        yield cfg
    finally:
        for key, old in reversed(saved):
            OmegaConf.update(cfg, key, old, merge=False)
        for key, old in saved:  # restored exactly: the next example starts from the base
            now = OmegaConf.select(cfg, key)
            assert (OmegaConf.to_container(now) if isinstance(now, Container) else now) == old


def keys_with(cfg: DictConfig, *overrides: str) -> Keys:
    with overridden(cfg, *overrides) as c:
        return keys(c)


class _Key(Exception):
    """Raised with the first key a function computes, to stop it right there."""


_STORE_KEY = cache.store_key
_CHECKPOINT_URL = optimize.checkpoint_url


def first_key(fn, *args) -> str:
    """The first ``cache.store_key`` that ``fn(*args)`` computes (it is stopped there: nothing
    is read, computed, drawn or written)."""
    def stop(stage: str, version: str, content: dict[str, Any]) -> str:
        raise _Key(_STORE_KEY(stage, version, content))

    with mock.patch.object(cache, "store_key", stop), pytest.raises(_Key) as caught:
        fn(*args)
    return caught.value.args[0]


def checkpoint(fit, pso) -> str:
    """The checkpoint URL the optimization uses (``optimize`` stopped right after it)."""
    def stop(fit, p):
        raise _Key(_CHECKPOINT_URL(fit, p))

    with mock.patch.object(optimize, "checkpoint_url", stop), pytest.raises(_Key) as caught:
        optimize.optimize(fit, pso)
    return caught.value.args[0]


def _never_drawn():
    raise AssertionError("a key computation drew a figure")


def figure_key(spec, label: str, inputs: Any) -> str:
    return first_key(figure_cache.cached_figure, spec.context, Path("/nonexistent"), label,
                     inputs, _never_drawn)


@dataclasses.dataclass
class Keys:
    spec: Any
    transition: cache.StoreRef
    viable: cache.StoreRef
    robust: dict[tuple[str, tuple[float, ...]], cache.StoreRef]  # (mode, noise box) ->
    threshold: dict[str, str]  # mode -> key
    figures: dict[str, str]  # label -> key
    checkpoint: str | None  # PSO checkpoint URL (an optimization run only)

    def stores(self) -> dict[str, str]:
        """Every store key of the run, by a name that does not depend on the key."""
        out = {"transition": self.transition.key, "viable": self.viable.key}
        out |= {f"robust:{m}:{box}": r.key for (m, box), r in self.robust.items()}
        out |= {f"threshold:{m}": k for m, k in self.threshold.items()}
        if self.checkpoint is not None:
            out["pso"] = checkpoint_key(self.checkpoint)
        return out

    def widths(self, mode: str, box: tuple[float, ...]) -> tuple[int, ...]:
        """The noise box in action nodes per side, computed here from the grid spacing."""
        actions = [a for a in self.spec.axes if a.role == "action"]
        return tuple(math.floor(e / ((a.hi - a.lo) / (a.n - 1)) + 1e-9)
                     for e, a in zip(box, actions, strict=True))


def checkpoint_key(url: str) -> str:
    return url.rsplit("-", 1)[1].removesuffix(".json")


def keys(cfg: DictConfig) -> Keys:
    """Every key a run of ``cfg`` uses, computed by the pipeline's own key functions."""
    plan = resolve_plan(cfg)
    spec = plan.main[0]
    t = transition_ref(spec)
    v = viable_ref(spec.stores, t)
    levels = [(eta,) for eta in spec.robust.eta] + [tuple(b) for b in spec.robust.boxes]
    grid = Grid(spec.axes)
    robust = {(m, box): robust_ref(spec.stores, grid, v, t, m, box)
              for m in spec.robust.modes for box in levels}
    threshold = ({m: threshold_ref(spec.stores, v, t, m).key
                  for m in spec.robust.modes} if spec.robust.threshold else {})
    # the figures' inputs as pipeline/run.py builds them
    op = spec.stage_settings("operating_point")
    if not (op.enabled and applies_to(spec.grid)):
        figs = {spec.dynamics.transition_figure: {"transition": t.url, "outline": None,
                                                  "bifurcation": bifurcation.VERSION},
                "fig:bifurcation": {"transition": t.url, "bifurcation": bifurcation.VERSION}}
        for m in spec.robust.modes:
            label = "fig:robustNoiseLevels" + ("" if m == "one_step" else f"_{m}")
            figs[label] = {"stores": {spec.model: [robust[(m, box)].url for box in levels]},
                           "eta": list(spec.robust.eta)}
    else:
        figs = {"fig:monokernel": {
            "designs": [{"label": spec.model, "viable": v.url,
                         "operating_point": vars(op),
                         "tol": spec.transition.tol}],
            "drawing": kernel_figure.DRAWING}}
    figures = {label: figure_key(spec, label, inputs) for label, inputs in figs.items()}
    url = checkpoint(plan.fitness, plan.pso) if plan.pso is not None else None
    return Keys(spec, t, v, robust, threshold, figures, url)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("keys") / "cache"


@pytest.fixture(scope="module")
def base(root) -> dict[str, DictConfig]:
    """The composed base config of every model (module scope: shared by the examples)."""
    return {name: compose_cfg(root, *overrides) for name, overrides in BASE.items()}


@pytest.fixture(scope="module")
def base_keys(base) -> dict[str, Keys]:
    return {name: keys(cfg) for name, cfg in base.items()}


# ---------------------------------------------------------------------------------------------
# strategies: one override each


def _fmt(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ",".join(_fmt(v) for v in value) + "]"
    return "null" if value is None else repr(value) if isinstance(value, float) else str(value)


def scaled(value: float, lo: float, hi: float) -> st.SearchStrategy[float]:
    """``value`` times a factor in [lo, hi] other than 1 (steps of 0.001)."""
    return (st.integers(round(lo * 1000), round(hi * 1000)).filter(lambda i: i != 1000)
            .map(lambda i: value * i / 1000))


@functools.cache
def psd_stiffness() -> st.SearchStrategy[list[int]]:
    """[k_v, k11, k22, kij] with k_v > 0 and K = [[k11, kij], [kij, k22]] positive semi-definite."""
    def build(kv: int, k11: int, k22: int, frac: float) -> list[int]:
        return [kv, k11, k22, int(frac * math.isqrt(k11 * k22))]

    return st.builds(build, st.integers(500, 30000), st.integers(0, 10000),
                     st.integers(0, 10000), st.floats(-1, 1))


@functools.cache
def param_overrides(model: str) -> st.SearchStrategy[tuple[str, str, Any]]:
    """(parameter, override, value) of one physical parameter of ``model``, a valid value that
    differs from the default."""
    params = MODULES[model].Params()
    factor = {"rest_angle_deg": (0.5, 1.05),  # < 180 deg
              "thigh_length": (0.9, 1.1), "shank_length": (0.9, 1.1),  # |l1 - l2| < l0 < l1 + l2
              "rest_length": (0.9, 1.1) if model == "monoped" else (0.5, 2.0),
              "hip_kp": (0.0, 2.0), "hip_kd": (0.0, 2.0),  # gains may be 0
              "knee_kp": (0.0, 2.0), "knee_kd": (0.0, 2.0)}
    options = []
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if isinstance(value, float):
            options.append(st.tuples(st.just(f.name), scaled(value, *factor.get(f.name,
                                                                                 (0.5, 2.0)))))
    if model == "monoped":
        options += [
            st.tuples(st.just("stiffness"), psd_stiffness().filter(
                lambda k: tuple(map(float, k)) != params.stiffness)),
            st.tuples(st.just("knee"), st.just("backward")),
            st.tuples(st.just("rest"), st.just("leg_length")),
            st.tuples(st.just("friction_mu"), scaled(1.0, 0.05, 2.0) | st.just(1.0)),
            st.tuples(st.just("hip_fail_height"), scaled(0.2, 0.0, 2.5)),
            st.tuples(st.just("contact"), st.just("bilateral_until_bottom")),
            st.tuples(st.just("flight_control"), st.just("pd")),
            st.tuples(st.just("max_contacts"), st.integers(1, 9) | st.integers(11, 50)),
        ]
    return st.one_of(options).map(lambda nv: (nv[0], f"model.{nv[0]}={_fmt(nv[1])}", nv[1]))


@functools.cache
def axis_overrides(model: str, grid: int) -> st.SearchStrategy[tuple[str, str, Any]]:
    """(model.axes.<axis>.<lo|hi|n>, override, value): a bound moved by up to an eighth of the
    range (inside the axis' bounds; the noise boxes and the operating point still fit), or
    another count."""
    options = []
    for a in MODULES[model].AXES:
        w = a.hi - a.lo
        for side, value in (("lo", a.lo), ("hi", a.hi)):
            lo, hi = a.bounds or (-math.inf, math.inf)
            moved = (st.integers(-100, 100).map(lambda i, v=value, w=w: v + w / 8 * i / 100)
                     .map(lambda v, lo=lo, hi=hi: min(max(v, lo), hi))
                     .filter(lambda v, base=value: v != base))
            options.append(st.tuples(st.just(f"model.axes.{a.name}.{side}"), moved))
        options.append(st.tuples(st.just(f"model.axes.{a.name}.n"),
                                 st.integers(2, 2 * grid).filter(lambda n: n != grid)))
    return st.one_of(options).map(lambda kv: (kv[0], f"{kv[0]}={_fmt(kv[1])}", kv[1]))


@functools.cache
def content_overrides(model: str) -> st.SearchStrategy[tuple[str, str, Any]]:
    """Anything that changes the transition map's content."""
    grid = int(BASE[model][1].split("=")[1])
    tols = (st.tuples(st.integers(1, 9), st.integers(4, 14)).map(lambda me: me[0] * 10.0 ** -me[1])
            .filter(lambda t: t != 1e-10))
    return st.one_of(
        param_overrides(model), axis_overrides(model, grid),
        st.integers(2, 2 * grid).filter(lambda n: n != grid).map(
            lambda n: ("grid", f"grid={n}", n)),
        tols.map(lambda t: ("transition.tol", f"transition.tol={t!r}", t)))


# ---------------------------------------------------------------------------------------------
# 1. content parameters: the transition key and everything downstream changes


def assert_all_changed(new: Keys, old: Keys) -> None:
    """Every store and figure key of ``new`` differs from every one of ``old``."""
    old_all = set(old.stores().values()) | set(old.figures.values())
    changed = {name: k for name, k in new.stores().items() if name != "pso"}
    assert not set(changed.values()) & old_all, (changed, old.stores())
    assert not set(new.figures.values()) & old_all, (new.figures, old.figures)


@pytest.mark.parametrize("model", sorted(MODULES))
@PROPERTY
@given(data=st.data())
def test_content_parameter_changes_transition_and_downstream(model, data, base, base_keys):
    path, override, value = data.draw(content_overrides(model), label="override")
    new = keys_with(base[model], override)
    old = base_keys[model]
    # the override took effect (else the property would hold vacuously)
    spec = new.spec
    if path.startswith("model.axes."):
        _, _, axis, side = path.split(".")
        assert getattr(next(a for a in spec.axes if a.name == axis), side) == value
    elif path == "grid":
        assert all(a.n == value for a in spec.axes)
    elif path == "transition.tol":
        assert spec.transition.tol == value
    else:
        got = getattr(spec.params, path)
        assert (tuple(map(float, got)) if isinstance(got, tuple) else got) == (
            tuple(map(float, value)) if isinstance(value, list) else value)
    assert new.transition.key != old.transition.key
    assert new.viable.key != old.viable.key
    assert new.robust.keys() == old.robust.keys() and new.threshold.keys() == old.threshold.keys()
    assert_all_changed(new, old)
    if model == "monoped":  # the swarm's fitness is Q_V on pso.grid^4 around the start point
        start_only = path in ("stiffness", "grid") or path.endswith(".n")
        assert (new.stores()["pso"] == old.stores()["pso"]) is start_only, path


# ---------------------------------------------------------------------------------------------
# 1b. version strings: a bump changes that stage's keys and those downstream, no others


def every_key(k: Keys) -> dict[str, str]:
    return k.stores() | k.figures


def _of_kind(name: str, kind: str) -> bool:
    """``kind`` is a stage ("robust": every robust:<mode>:<box>) or a figure label prefix."""
    return name.startswith(kind) if ":" in kind else name.split(":")[0] == kind


DOWNSTREAM = {  # (module, attribute) -> what depends on it (figures hash their inputs' URLs)
    (transition_store.TransitionStage, "version"): ("transition", "viable", "robust",
                                                    "threshold", "fig", "pso"),
    (viable_store.ViableStage, "version"): ("viable", "robust", "threshold",
                                            "fig:robustNoiseLevels", "fig:monokernel", "pso"),
    (robust_store.RobustLevelStage, "version"): ("robust", "fig:robustNoiseLevels"),
    (robust_store.MarginStage, "version"): ("threshold",),
    (figure_cache, "VERSION"): ("fig",),
    (bifurcation, "VERSION"): ("fig:slipT", "fig:rummelT", "fig:bifurcation"),
    (optimize, "VERSION"): ("pso",),
    ("model", "VERSION"): ("transition", "viable", "robust", "threshold", "fig", "pso"),
}


@pytest.mark.parametrize("model", ["nslip", "monoped"])
@pytest.mark.parametrize(("module", "attr"), list(DOWNSTREAM),
                         ids=[f"{getattr(m, '__name__', m)}.{a}" for m, a in DOWNSTREAM])
def test_version_bump_changes_the_stage_and_downstream_only(model, module, attr, base,
                                                            base_keys):
    old = base_keys[model]
    bump = (model_version(MODULES[model], "bumped") if module == "model"
            else mock.patch.object(module, attr, "bumped"))
    with bump:
        new = keys(base[model])
    changed = {n for n, k in every_key(new).items() if k != every_key(old)[n]}
    expected = {n for n in every_key(old)
                if any(_of_kind(n, kind) for kind in DOWNSTREAM[(module, attr)])}
    assert changed == expected
    assert every_key(new).keys() == every_key(old).keys()


@pytest.mark.parametrize(("module", "attr"), [(transition_store.TransitionStage, "version"),
                                              (viable_store.ViableStage, "version")])
def test_pso_checkpoint_follows_the_fitness_stages(module, attr, base, base_keys):
    with mock.patch.object(module, attr, "bumped"):
        new = keys(base["monoped"])
    assert new.stores()["pso"] != base_keys["monoped"].stores()["pso"]


def one_of_each(model: str) -> dict[str, str]:
    """A valid change of every parameter, axis bound and count, the grid and the tolerance."""
    params = MODULES[model].Params()
    out = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        out[f.name] = _fmt(value * 1.01 if isinstance(value, float) else {
            "stiffness": [8100, 5000, 900, -500], "knee": "backward", "rest": "leg_length",
            "friction_mu": 0.5, "contact": "bilateral_until_bottom", "max_contacts": 3,
            "flight_control": "pd"}[f.name])
    out = {f"model.{k}": v for k, v in out.items()}
    for a in MODULES[model].AXES:
        step = (a.hi - a.lo) / 20
        out |= {f"model.axes.{a.name}.lo": _fmt(a.lo + step),
                f"model.axes.{a.name}.hi": _fmt(a.hi - step), f"model.axes.{a.name}.n": "5"}
    return out | {"grid": "9", "transition.tol": "1e-09"}


@pytest.mark.parametrize("model", sorted(MODULES))
def test_every_content_parameter_has_its_own_transition_key(model, base, base_keys):
    """Deterministic companion of the property: every parameter, one change each; all the
    transition keys differ from each other and from the base's."""
    old = base_keys[model]
    seen = {old.transition.key: "base"}
    for key, value in one_of_each(model).items():
        new = keys_with(base[model], f"{key}={value}")
        assert seen.setdefault(new.transition.key, key) == key, (key, seen[new.transition.key])
        assert_all_changed(new, old)
        if model == "monoped":
            start_only = key in ("model.stiffness", "grid") or key.endswith(".n")
            assert (new.stores()["pso"] == old.stores()["pso"]) is start_only, key


# ---------------------------------------------------------------------------------------------
# 2. robust settings: robust keys only (keyed by the noise box in grid nodes), never upstream


@functools.cache
def robust_overrides(model: str) -> st.SearchStrategy[list[str]]:
    modes = st.lists(st.sampled_from(["invariant", "one_step"]), min_size=1, max_size=2,
                     unique=True)
    if model == "monoped":  # two action axes: noise boxes; alpha 0-45 deg, lambda 1-2
        boxes = st.lists(st.tuples(st.integers(0, 90).map(lambda i: i / 4),
                                   st.integers(0, 50).map(lambda i: i / 100)),
                         max_size=3, unique=True).map(lambda bs: [list(b) for b in bs])
        levels = boxes.map(lambda b: f"robust.boxes={_fmt(b)}")
    else:  # alpha -10-70 deg: eta up to 40 deg
        etas = st.lists(st.integers(0, 160).map(lambda i: i / 4), max_size=4, unique=True)
        levels = etas.map(lambda e: f"robust.eta_deg={_fmt(e)}")
    return st.tuples(levels, modes.map(lambda m: f"robust.modes={_fmt(m)}"),
                     st.booleans().map(lambda b: f"robust.threshold={str(b).lower()}")).map(
        lambda t: list(t))


@pytest.mark.parametrize("model", sorted(MODULES))
@PROPERTY
@given(data=st.data())
def test_robust_settings_change_only_robust_keys(model, data, base, base_keys):
    overrides = data.draw(robust_overrides(model), label="overrides")
    new = keys_with(base[model], *overrides)
    old = base_keys[model]
    assert new.transition == old.transition
    assert new.viable == old.viable
    assert new.checkpoint == old.checkpoint
    for label in ("fig:slipT", "fig:rummelT", "fig:bifurcation", "fig:monokernel"):
        assert new.figures.get(label) == old.figures.get(label)
    # the threshold depends on the viable store and the mode only
    assert new.threshold == ({m: k for m, k in old.threshold.items() if m in new.spec.robust.modes}
                             if new.spec.robust.threshold else {})
    assert set(new.threshold) == (set(new.spec.robust.modes) if new.spec.robust.threshold
                                  else set())
    assert len(set(new.threshold.values())) == len(new.threshold)  # one per mode
    # a robust key is a one-to-one function of (mode, half-widths in nodes)
    by_key: dict[str, tuple[str, tuple[int, ...]]] = {}
    for k in (new, old):
        for (mode, box), ref in k.robust.items():
            what = (mode, k.widths(mode, box))
            assert by_key.setdefault(ref.key, what) == what, (ref.key, what, by_key[ref.key])
    assert len(set(by_key.values())) == len(by_key)
    assert not set(by_key) & {new.transition.key, new.viable.key, *new.threshold.values()}


# ---------------------------------------------------------------------------------------------
# 3. settings that do not affect content: no store key changes


@functools.cache
def noncontent_overrides(model: str, root: Path) -> st.SearchStrategy[dict[str, str]]:
    """Several of: figure style, cluster, progress, force, chunking, store root."""
    roots = [root.parent / f"other{i}" for i in range(3)] + [root]
    return st.fixed_dictionaries({}, optional={
        "figures.dpi": st.integers(10, 600).map(str),
        "figures.pdf": st.booleans().map(lambda b: str(b).lower()),
        "cluster.address": st.integers(1024, 65535).map(lambda p: f"tcp://127.0.0.1:{p}"),
        "cluster.n_workers": st.integers(1, 64).map(str) | st.just("null"),
        "cluster.processes": st.sampled_from(["true", "false", "null"]),
        "progress": st.sampled_from(["true", "false", "null"]),
        "force": st.booleans().map(lambda b: str(b).lower()),
        "transition.chunk_points": st.integers(1, 10**7).map(str),
        "blocks.points": st.integers(1, 10**7).map(str),
        "figures.max_pixels": st.integers(2, 5000).map(str),
        "store.root": st.sampled_from(roots).map(str),
    })


@pytest.mark.parametrize("model", sorted(MODULES))
@PROPERTY
@given(data=st.data())
def test_noncontent_settings_change_no_store_key(model, data, root, base, base_keys):
    """Chunking is not part of the key, by design: every point is simulated on its own from
    the same grid coordinates whatever the chunk, so the map's content does not depend on it
    (docs/user-guide.md, 'Outputs': keyed by exactly what determines the content); a
    complete store is reused whatever chunking it was written with, and an incomplete one with
    other chunking is started over (pipeline/stages/transition/store.py plan_transition_stores)."""
    drawn = data.draw(noncontent_overrides(model, root), label="overrides")
    new = keys_with(base[model], *(f"{k}={v}" for k, v in drawn.items()))
    old = base_keys[model]
    assert new.stores() == old.stores()
    spec = new.spec
    # the overrides took effect
    assert spec.context.figures.dpi == int(drawn.get("figures.dpi", 200))
    assert spec.transition.chunk_points == int(drawn.get("transition.chunk_points", 16384))
    assert spec.context.cluster.address == drawn.get("cluster.address")
    new_root = str(Path(drawn.get("store.root", root)))
    assert spec.context.store_root == new_root
    for ref in (new.transition, new.viable, *new.robust.values()):
        assert ref.url == f"{new_root}/{ref.stage}/{model}-{ref.key}.zarr"
    if new.checkpoint is not None:
        assert new.checkpoint == f"{new_root}/pso/{model}-{old.stores()['pso']}.json"
    # figure keys hold store paths relative to the root: the same across roots
    assert spec.blocks.points == int(drawn.get("blocks.points", 4_000_000))
    style = {"figures.dpi": "200", "figures.max_pixels": "1000"}  # the defaults
    same_style = all(drawn.get(k, v) == v for k, v in style.items())
    for label, key in new.figures.items():
        assert (key == old.figures[label]) is same_style, label


def test_hydra_run_dir_changes_no_key(root, base_keys):
    cfg = compose_cfg(root, *BASE["nslip"], "hydra.run.dir=/tmp/elsewhere/run",
                      "hydra.job.chdir=true", hydra_config=True)
    assert cfg.hydra.run.dir == "/tmp/elsewhere/run"
    new, old = keys(cfg), base_keys["nslip"]
    assert (new.stores(), new.figures, new.transition.url) == (
        old.stores(), old.figures, old.transition.url)


@pytest.mark.parametrize("model", ["nslip", "monoped"])
def test_store_root_changes_no_figure_key(model, root, base, base_keys):
    new = keys_with(base[model], f"store.root={root.parent / 'moved'}")
    assert new.stores() == base_keys[model].stores()  # holds
    assert new.figures == base_keys[model].figures


def test_kernel_figure_key_changes_with_its_printed_width_and_style(base, base_keys):
    old = base_keys["monoped"]
    for override in ("figures.width=column", "figures.style=classic"):
        new = keys_with(base["monoped"], override)
        assert new.stores() == old.stores()
        assert new.figures["fig:monokernel"] != old.figures["fig:monokernel"], override
    # "text" is the width the paper prints it at: the same figure as "paper"
    same = keys_with(base["monoped"], "figures.width=text")
    assert same.figures["fig:monokernel"] == old.figures["fig:monokernel"]


def test_robust_figure_key_changes_with_its_titles(base, base_keys):
    a = keys_with(base["nslip"], "robust.eta_deg=[2.5]")
    b = keys_with(base["nslip"], "robust.eta_deg=[3.0]")
    assert a.robust[("one_step", (2.5,))] == b.robust[("one_step", (3.0,))]  # holds (0 nodes)
    assert a.figures["fig:robustNoiseLevels"] != b.figures["fig:robustNoiseLevels"]


# ---------------------------------------------------------------------------------------------
# 4. determinism and equivalent spellings


def test_same_config_composed_again_gives_the_same_keys(root, base, base_keys):
    old = base_keys["nslip"]
    for again in (keys(compose_cfg(root, *BASE["nslip"])), keys(base["nslip"])):
        assert (again.stores(), again.figures, again.transition.url) == (
            old.stores(), old.figures, old.transition.url)


SPELLINGS = {  # model -> the base config spelled otherwise (a fresh composition each)
    "slip": ("model=slip", "grid=800", "model.axes.s.n=20", "model.axes.alpha.n=20",
             "model.energy=1860", "model.axes.s.hi=1"),
    "nslip": (*BASE["nslip"], "model.energy=1860.0", "transition.tol=0.0000000001",
              "model.rest_angle_deg=170", "model.axes.alpha.lo=-10"),
    "monoped": ("model=monoped", "grid=20", "model.axes.y.n=8", "model.axes.xdot.n=8",
                "model.axes.alpha.n=8", "model.axes.lambda.n=8", "pso.enabled=true",
                "pso.grid=6", "model.stiffness=[8000,0,0,0]", "model.friction_mu=0.80",
                "pso.box.kij=[-2000,2000]", "robust.boxes=[[5,0.1]]"),
}


@pytest.mark.parametrize("model", sorted(SPELLINGS))
def test_equivalent_spellings_give_the_same_keys(model, root, base_keys):
    """grid=N or model.axes.<axis>.n=N for every axis; 1860 or 1860.0; 1e-10 written out."""
    new, old = keys(compose_cfg(root, *SPELLINGS[model])), base_keys[model]
    assert (new.stores(), new.figures) == (old.stores(), old.figures)


@PROPERTY_MORE
@given(model=st.sampled_from(sorted(MODULES)), n=st.integers(2, 40), data=st.data())
def test_grid_equals_every_axis_count(model, n, data, base):
    model_n = [f"model.axes.{a.name}.n={n}" for a in MODULES[model].AXES]
    other = data.draw(st.integers(2, 40), label="grid")
    by_grid = keys_with(base[model], f"grid={n}")
    by_axes = keys_with(base[model], f"grid={other}", *model_n)
    assert by_grid.stores() == by_axes.stores() and by_grid.figures == by_axes.figures


@PROPERTY_MORE
@given(model=st.sampled_from(sorted(MODULES)), data=st.data())
def test_integer_and_float_spellings_give_the_same_key(model, data, base):
    floats = [f.name for f in dataclasses.fields(MODULES[model].Params)
              if isinstance(f.default, float) and f.name not in (
                  "thigh_length", "shank_length", "rest_length", "rest_angle_deg")]
    name = data.draw(st.sampled_from(floats), label="parameter")
    value = data.draw(st.integers(1, 5000), label="value")
    as_int = keys_with(base[model], f"model.{name}={value}")
    as_float = keys_with(base[model], f"model.{name}={float(value)!r}")
    assert as_int.stores() == as_float.stores()


def test_fast_overrides_match_composition(root, base):
    """The properties' shortcut (overrides applied to a composed config) is what Hydra does."""
    for model, overrides in [
            ("slip", ("model.energy=2000.5", "model.axes.alpha.lo=-5", "transition.tol=3e-08")),
            ("nslip", ("grid=31", "robust.eta_deg=[0,5.5]", "robust.modes=[one_step]")),
            ("monoped", ("model.stiffness=[8100,5000,900,-500]", "model.knee=backward",
                         "model.friction_mu=0.6", "robust.boxes=[[2.5,0.05],[5,0.1]]",
                         "pso.box.k_v=[1000.0,20000.0]", "pso.seed=3", "figures.dpi=72"))]:
        fast = keys_with(base[model], *overrides)
        composed = keys(compose_cfg(root, *BASE[model], *overrides))
        assert (fast.stores(), fast.figures) == (composed.stores(), composed.figures)
        assert fast.stores() != keys(base[model]).stores()


def test_derived_runs_share_the_direct_runs_stores(base):
    """A sweep energy, a resolution grid and an optimization's design are ordinary stores: the
    same keys as running that energy, grid or design directly."""
    with overridden(base["nslip"], "sweep.enabled=true", "sweep.energies_J=[2000,2500]",
                    "resolution.grids=[12]") as cfg:
        plan = resolve_plan(cfg)
    for spec, direct in zip(plan.sweep, ("model.energy=2000", "model.energy=2500"), strict=True):
        assert transition_ref(spec) == keys_with(base["nslip"], direct).transition
    (_, _, spec), = plan.resolution
    assert transition_ref(spec) == keys_with(base["nslip"], "grid=12").transition
    with overridden(base["nslip"], "resolution.grids=[12]", "resolution.refine=4") as cfg:
        (_, _, refined), = resolve_plan(cfg).resolution
    assert transition_ref(refined) == keys_with(base["nslip"], "grid=12",
                                                "transition.refine=4").transition
    mono = keys(base["monoped"])
    fit = optimize.with_parameter(mono.spec, "stiffness", [8100, 5000, 900, -500], grid=6)
    direct = keys_with(base["monoped"], "grid=6", "model.stiffness=[8100,5000,900,-500]")
    assert transition_ref(fit) == direct.transition
    assert viable_ref(fit.stores, transition_ref(fit)) == direct.viable


# ---------------------------------------------------------------------------------------------
# 5. the PSO checkpoint: keyed by what decides the swarm's trajectory


@functools.cache
def pso_overrides() -> st.SearchStrategy[tuple[bool, str]]:
    """(whether the checkpoint key must change, override)."""
    def box(name: str, lo: float, hi: float) -> st.SearchStrategy[str]:
        """[lo, hi] with lo moved by up to 1000 and hi raised by 100 to 5000 (always changed)."""
        moved = st.tuples(st.integers(-10, 10).map(lambda i: lo + 100.0 * i),
                          st.integers(1, 50).map(lambda i: hi + 100.0 * i))
        return moved.map(lambda b: f"pso.box.{name}={_fmt(list(b))}")

    changes = st.one_of(
        st.integers(1, 10**6).map(lambda s: f"pso.seed={s}"),
        st.integers(1, 60).filter(lambda p: p != 25).map(lambda p: f"pso.particles={p}"),
        st.integers(2, 12).filter(lambda g: g != 6).map(lambda g: f"pso.grid={g}"),
        st.sampled_from([0.0, 1e-6, 3e-5, 1e-3]).map(lambda t: f"pso.tol={t!r}"),
        box("k_v", 2000.0, 16000.0), box("k11", 0.0, 10000.0), box("kij", -2000.0, 2000.0),
        param_overrides("monoped").filter(lambda p: p[0] != "stiffness").map(lambda p: p[1]),
        axis_overrides("monoped", 8).filter(lambda p: not p[0].endswith(".n")).map(
            lambda p: p[1]),
        st.just("transition.tol=1e-09"))
    same = st.one_of(
        st.integers(1, 100).filter(lambda m: m != 30).map(lambda m: f"pso.max_iter={m}"),
        psd_stiffness().map(lambda k: f"pso.designs.baseline={_fmt(k)}"),
        psd_stiffness().map(lambda k: f"pso.designs.paper_optimum={_fmt(k)}"),
        st.lists(st.integers(100, 90000), min_size=1, max_size=5).map(
            lambda kv: f"pso.linear_kv={_fmt(kv)}"),
        psd_stiffness().filter(lambda k: k != [8000, 0, 0, 0]).map(
            lambda k: f"model.stiffness={_fmt(k)}"),
        st.integers(2, 16).filter(lambda g: g != 8).map(lambda g: f"grid={g}"),
        axis_overrides("monoped", 8).filter(lambda p: p[0].endswith(".n")).map(lambda p: p[1]),
        robust_overrides("monoped").map(lambda o: o[0]),
        st.integers(10, 600).map(lambda d: f"figures.dpi={d}"),
        st.integers(1, 10**7).map(lambda c: f"transition.chunk_points={c}"))
    return st.tuples(st.just(True), changes) | st.tuples(st.just(False), same)


@settings(PROPERTY, max_examples=30)
@given(case=pso_overrides())
@example(case=(True, "transition.tol=1e-09"))
@example(case=(True, "pso.grid=8"))
@example(case=(True, "pso.box.k22=[0.0,12000.0]"))
@example(case=(True, "model.axes.lambda.hi=2.1"))
@example(case=(False, "pso.max_iter=100"))
@example(case=(False, "model.stiffness=[8100,5000,900,-500]"))
@example(case=(False, "model.axes.alpha.n=12"))
@example(case=(False, "pso.designs.baseline=[9000,0,0,0]"))
def test_pso_checkpoint_key(case, base, base_keys):
    changes, override = case
    new = keys_with(base["monoped"], override)
    old = base_keys["monoped"]
    assert (checkpoint_key(new.checkpoint) != checkpoint_key(old.checkpoint)) is changes
    if override.startswith(("model.", "grid=", "transition.tol")):
        assert new.transition != old.transition  # the main run's map changes all the same
    elif not override.startswith("robust."):
        assert new.stores() | {"pso": ""} == old.stores() | {"pso": ""}
