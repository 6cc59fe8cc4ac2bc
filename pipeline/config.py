"""Typed configuration: structured-config schemas registered in Hydra's ConfigStore.

Every config group under ``conf/`` has a schema here, so a misspelled key or a wrong type
fails when Hydra composes the config, before anything runs. Model schemas are built from
each model module's ``Params`` dataclass and ``AXES`` (adding a model is adding its module and
its ``conf/model/<name>.yaml``). :func:`resolve` turns a composed config into a frozen
:class:`RunSpec` and checks every value (SPEC §8), raising :class:`ConfigError` with one line.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import socket
import threading
import typing
import uuid
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from models.base import Axis, Model, ModelContractError
from pipeline import model_registry
from pipeline.derived import StoreContext

MAX_POINTS = 4e9  # a grid larger than this is a typo, not a plan (800^4 would be 4e11)
STORE_PROBE_TIMEOUT_S = 5.0  # a store root that does not answer the write probe in this time
# is unreachable (s3fs and botocore retry a refused connection for about half a minute)


class ConfigError(ValueError):
    """A configuration that cannot work; the message names the key and the reason."""


@dataclass
class AxisConfig:
    lo: float = MISSING  # in the axis' config unit (degrees for angles)
    hi: float = MISSING
    n: int | None = None  # null: take the top-level `grid`


@dataclass
class StoreConfig:
    root: str = "outputs/cache"  # local path or fsspec URL


@dataclass
class ClusterConfig:
    address: str | None = None  # tcp://HOST:PORT of an existing scheduler; null: embedded
    n_workers: int | None = None  # embedded cluster: null = one per core
    processes: bool = True  # embedded cluster: worker processes (threads if false)


@dataclass
class TransitionConfig:
    chunk_points: int = 16384  # target points per chunk (one Dask task each)
    tol: float = 1e-10  # integrator rtol = atol


@dataclass
class RobustConfig:
    # noise levels eta (half-width of the box, in the action axis' unit: degrees for alpha)
    eta_deg: list[float] = field(default_factory=lambda: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5,
                                                          15.0, 17.5, 20.0])
    # noise boxes for models with several action axes: one half-width per action axis each,
    # in the axes' config units (e.g. [[5.0, 0.1]] for alpha in deg and lambda)
    boxes: list[Any] = field(default_factory=list)  # list of lists (OmegaConf cannot coerce
    # ints inside nested typed lists, so the numbers are checked and converted in resolve)
    modes: list[str] = field(default_factory=lambda: ["invariant", "one_step"])
    threshold: bool = True  # report the noise threshold of every mode


@dataclass
class SweepConfig:
    """Energy sweep (paper Fig. stepdown): S_R of the run's model at each total energy."""

    enabled: bool = False
    energies_J: list[float] = field(default_factory=lambda: [1860.0, *range(1000, 7201, 200)])
    eta_deg: float = 7.5
    mode: str = "one_step"
    speeds_mps: list[float] = field(default_factory=lambda: [3.2, 5.8, 10.8])  # isolines


@dataclass
class OperatingPointConfig:
    """The fixed-point action at one state and noisy actions around it (fig:monokernel); used
    by models with as many action axes as state axes, and more than one state axis."""

    state: list[float] = field(default_factory=lambda: [1.0, 1.0])  # state axes' config units
    eta: list[float] = field(default_factory=lambda: [5.0, 0.1])  # half-width per action axis
    samples: int = 50  # actions within eta of the fixed-point action, as many between eta, 2 eta
    seed: int = 0
    inset_points: int = 61  # per action axis: the inset's action grid, simulated at the state


@dataclass
class ResolutionConfig:
    """Resolution study: the hypervolume |Q_V| / |Q| of every main model at these grids."""

    grids: list[int] = field(default_factory=list)  # empty: no study


@dataclass
class PSOConfig:
    """Particle swarm over a vector parameter of the model (SPEC §9: the monoped's virtual leg
    compliance [k_v, k11, k22, kij]); fitness = the Q_V hypervolume on a grid^d grid."""

    enabled: bool = False
    parameter: str = "stiffness"  # the model parameter (a vector) to optimize
    # [lo, hi] per component, in the parameter's config units, in the parameter's order
    box: dict[str, list[float]] = field(default_factory=lambda: {
        "k_v": [2000.0, 16000.0], "k11": [0.0, 10000.0], "k22": [0.0, 10000.0],
        "kij": [-2000.0, 2000.0]})
    particles: int = 25
    seed: int = 0
    grid: int = 20  # points per axis of the fitness grid (20: the paper's 160,000 points)
    tol: float = 1e-5  # stop when the variance of the particles' current fitness is below
    max_iter: int = 30
    # designs to put beside the optimum (same grid): label -> parameter value
    designs: dict[str, list[float]] = field(default_factory=lambda: {
        "baseline": [8000.0, 0.0, 0.0, 0.0], "paper_optimum": [8100.0, 5000.0, 900.0, -500.0]})
    # control experiment: purely linear virtual springs [k_v, 0, 0, 0] at these k_v (N/m),
    # beside the linear spring of the optimum's small-deflection radial stiffness
    linear_kv: list[float] = field(default_factory=lambda: [
        2000.0, 4000.0, 8000.0, 16000.0, 24000.0, 32000.0, 48000.0, 64000.0])


@dataclass
class SwitchesConfig:
    """Switch study: every main model again with each variant's model settings (a study of
    modelling readings, e.g. contact or friction), side by side in one table."""

    # label -> {model: {param: value}, grid_split: {axis: n}} (both optional); empty: no study
    variants: dict[str, Any] = field(default_factory=dict)


@dataclass
class CompareConfig:
    """Models to compute side by side (each a full model config: /model@compare.models.X)."""

    models: dict[str, Any] = field(default_factory=dict)


@dataclass
class FiguresConfig:
    dpi: int = 200
    pdf: bool = False
    max_pixels: int = 1000  # maps with more nodes per axis are drawn from every k-th node


@dataclass
class BlocksConfig:
    points: int = 4_000_000  # grid points per block of the set computations (one task each)


@dataclass
class Config:
    model: Any = MISSING
    grid: int = 800
    # points per axis by axis name, where model.axes.<axis>.n is null (before `grid`): e.g. the
    # monoped's 160,000 points as 10 x 10 states x 40 x 40 actions (grid_split=states10_actions40)
    grid_split: dict[str, int] = field(default_factory=dict)
    force: bool = False  # recompute every store, even complete ones
    progress: bool | None = None  # null: a bar when stderr is a terminal and not under CI
    store: StoreConfig = field(default_factory=StoreConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    transition: TransitionConfig = field(default_factory=TransitionConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)
    operating_point: OperatingPointConfig = field(default_factory=OperatingPointConfig)
    resolution: ResolutionConfig = field(default_factory=ResolutionConfig)
    switches: SwitchesConfig = field(default_factory=SwitchesConfig)
    pso: PSOConfig = field(default_factory=PSOConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    blocks: BlocksConfig = field(default_factory=BlocksConfig)
    # stages a run adds after the robust sets, per model: label -> {target: "module:Class",
    # and the class's own parameters} (see pipeline.analysis.StageInputs); empty: none
    stages: dict[str, Any] = field(default_factory=dict)


def model_schema(model: Model) -> type:
    """Schema of ``conf/model/<NAME>.yaml``: name, axes (lo, hi, n) and the physical params."""
    # a dict node, not a dataclass: axis names may be Python keywords (the monoped's lambda);
    # Hydra's struct mode still rejects an unknown axis name at compose time
    defaults = {a.name: AxisConfig(lo=a.lo, hi=a.hi, n=None) for a in model.axes}
    hints = typing.get_type_hints(model.params)
    params = [(f.name, hints[f.name], field(default=f.default))
              for f in dataclasses.fields(model.params)]
    return dataclasses.make_dataclass(
        f"{model.name}_model",
        [("name", str, field(default=model.name)),
         # the model's module, for a model of one's own (null: the built-in models.<name>)
         ("module", str | None, field(default=None)),
         ("axes", dict[str, AxisConfig], field(default_factory=lambda: dict(defaults))),
         *params],
    )


def register() -> None:
    """Register the schemas: ``config_schema`` and ``<group>/<name>_schema`` per group."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="cluster", name="cluster_schema", node=ClusterConfig)
    cs.store(group="transition", name="transition_schema", node=TransitionConfig)
    cs.store(group="robust", name="robust_schema", node=RobustConfig)
    cs.store(group="sweep", name="sweep_schema", node=SweepConfig)
    cs.store(group="figures", name="figures_schema", node=FiguresConfig)
    cs.store(group="blocks", name="blocks_schema", node=BlocksConfig)
    cs.store(group="operating_point", name="operating_point_schema", node=OperatingPointConfig)
    cs.store(group="resolution", name="resolution_schema", node=ResolutionConfig)
    cs.store(group="switches", name="switches_schema", node=SwitchesConfig)
    cs.store(group="pso", name="pso_schema", node=PSOConfig)
    cs.store(group="store", name="store_schema", node=StoreConfig)
    for name, model in model_registry.discover().items():
        cs.store(group="model", name=f"{name}_schema", node=model_schema(model))


@dataclass(frozen=True)
class RunSpec:
    """Everything a run needs, checked and frozen (picklable, sent to Dask workers)."""

    model: str
    params: Any  # the model's Params
    axes: tuple[Axis, ...]
    store_root: str
    transition: TransitionConfig
    robust: RobustConfig
    figures: FiguresConfig
    cluster: ClusterConfig
    force: bool
    progress: bool | None
    operating_point: OperatingPointConfig | None = None  # None: not a model it applies to
    blocks: BlocksConfig = field(default_factory=BlocksConfig)
    model_module: str | None = None  # the model's module (None: the built-in models.<name>)

    @property
    def dynamics(self) -> Model:
        """The model: its kernel, Q-space and declared capabilities."""
        return model_registry.load(self.model, self.model_module)

    @property
    def design(self) -> dict[str, Any] | None:
        """The model's design parameter (what an optimization varies) and its value here."""
        model = self.dynamics
        if model.design is None:
            return None
        return {"parameter": model.design, "components": list(model.design_components),
                "value": list(getattr(self.params, model.design))}

    @property
    def stores(self) -> StoreContext:
        """Where this run's stores live, and whether it may reuse them."""
        return StoreContext(self.store_root, self.model, self.force)


def resolve(cfg: DictConfig) -> RunSpec:
    """Check a composed config (SPEC §8) and freeze it; raises ConfigError on bad input."""
    try:
        return _resolve(cfg)
    except OmegaConfBaseException as exc:  # e.g. a missing value: still one line
        raise ConfigError(f"{getattr(exc, 'full_key', '') or 'config'}: {exc}".splitlines()[0]
                          ) from None


def _resolve(cfg: DictConfig) -> RunSpec:
    name, module = cfg.model.name, OmegaConf.select(cfg, "model.module", default=None)
    model = _checked_model(name, module)
    schema = OmegaConf.get_type(cfg.model)
    if schema is None or schema is dict:  # a model config of one's own: typed here
        cfg = cfg.copy()
        cfg.model = OmegaConf.merge(OmegaConf.structured(model_schema(model)), cfg.model)
        schema = OmegaConf.get_type(cfg.model)
    if schema is not None and schema.__name__.endswith("_model") and schema.__name__ != (
            f"{name}_model"):
        raise ConfigError(f"model.name: '{name}' does not match the selected model config; "
                          f"choose the model with model={name}")
    axes = []
    split = dict(cfg.grid_split)
    unknown = sorted(set(split) - {a.name for a in model.axes})
    if unknown:
        raise ConfigError(f"grid_split: model '{name}' has no axis {', '.join(unknown)} "
                          f"(axes: {', '.join(a.name for a in model.axes)})")
    for default in model.axes:
        a = cfg.model.axes[default.name]
        key = f"model.axes.{default.name}"
        if a.n is not None:
            n, where = a.n, f"{key}.n"
        elif default.name in split:
            n, where = split[default.name], f"grid_split.{default.name}"
        else:
            n, where = cfg.grid, "grid"
        if n < 2:
            raise ConfigError(f"{where}: must be >= 2 (got {n})")
        if not (math.isfinite(a.lo) and math.isfinite(a.hi) and a.lo < a.hi):
            raise ConfigError(f"{key}: lo must be < hi, both finite (got lo={a.lo}, hi={a.hi})")
        if default.bounds and not default.bounds[0] <= a.lo < a.hi <= default.bounds[1]:
            raise ConfigError(f"{key}: must lie in [{default.bounds[0]:g}, "
                              f"{default.bounds[1]:g}] {default.unit} (got [{a.lo}, {a.hi}])")
        axes.append(dataclasses.replace(default, lo=float(a.lo), hi=float(a.hi), n=int(n)))
    n_points = math.prod(a.n for a in axes)
    if n_points > MAX_POINTS:
        shape = " x ".join(str(a.n) for a in axes)
        raise ConfigError(f"grid: {shape} = {n_points:.3g} points is more than {MAX_POINTS:.0e}; "
                          f"set a smaller grid (e.g. grid=20 for a 4-D model)")
    values = OmegaConf.to_container(cfg.model, resolve=True)
    params = model.params(**{f.name: tuple(values[f.name]) if isinstance(values[f.name], list)
                             else values[f.name] for f in dataclasses.fields(model.params)})
    problems = model.check(params)
    if problems:
        raise ConfigError(problems[0])
    transition = TransitionConfig(**OmegaConf.to_container(cfg.transition, resolve=True))
    if transition.chunk_points < 1:
        raise ConfigError(f"transition.chunk_points: must be >= 1 (got {transition.chunk_points})")
    if not 0 < transition.tol < 1e-3:
        raise ConfigError(f"transition.tol: must be in (0, 1e-3) (got {transition.tol})")
    cluster = ClusterConfig(**OmegaConf.to_container(cfg.cluster, resolve=True))
    if cluster.n_workers is not None and cluster.n_workers < 1:
        raise ConfigError(f"cluster.n_workers: must be >= 1 (got {cluster.n_workers})")
    if cluster.address is not None and "://" not in cluster.address:
        raise ConfigError(f"cluster.address: expected tcp://HOST:PORT (got '{cluster.address}')")
    robust = _checked_robust(cfg, axes)
    figures = FiguresConfig(**OmegaConf.to_container(cfg.figures, resolve=True))
    if figures.dpi < 10:
        raise ConfigError(f"figures.dpi: must be >= 10 (got {figures.dpi})")
    if figures.max_pixels < 2:
        raise ConfigError(f"figures.max_pixels: must be >= 2 (got {figures.max_pixels})")
    blocks = BlocksConfig(**OmegaConf.to_container(cfg.blocks, resolve=True))
    if blocks.points < 1:
        raise ConfigError(f"blocks.points: must be >= 1 (got {blocks.points})")
    operating_point = _checked_operating_point(cfg, axes)
    root = _checked_store_root(cfg.store.root)
    return RunSpec(name, params, tuple(axes), root, transition, robust, figures, cluster,
                   bool(cfg.force), cfg.progress, operating_point, blocks, module)


def _checked_model(name: str, module: str | None) -> Model:
    """The model a config names, checked against the model contract."""
    if module is None and name not in model_registry.discover():
        raise ConfigError(f"model: unknown model '{name}' (built in: "
                          f"{', '.join(sorted(model_registry.discover()))}; a model of your own "
                          "names its module with model.module)")
    try:
        return model_registry.load(name, module)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"model.module: cannot import '{module}' ({exc})") from None
    except ModelContractError as exc:
        raise ConfigError(f"model: {exc}") from None


def _checked_operating_point(cfg: DictConfig, axes: list[Axis]) -> OperatingPointConfig | None:
    states = [a for a in axes if a.role == "state"]
    actions = [a for a in axes if a.role == "action"]
    if len(states) < 2 or len(actions) != len(states):
        return None  # the spring-mass models: their fixed points are the bifurcation stage's
    op = OperatingPointConfig(**OmegaConf.to_container(cfg.operating_point, resolve=True))
    key = "operating_point"
    if len(op.state) != len(states):
        raise ConfigError(f"{key}.state: needs one value per state axis "
                          f"({', '.join(a.name for a in states)}; got {op.state})")
    for v, a in zip(op.state, states, strict=True):
        if not (math.isfinite(v) and a.lo <= v <= a.hi):
            raise ConfigError(f"{key}.state: {a.name} = {v} lies outside the grid "
                              f"[{a.lo:g}, {a.hi:g}] {a.unit}")
    if len(op.eta) != len(actions):
        raise ConfigError(f"{key}.eta: needs one half-width per action axis "
                          f"({', '.join(a.name for a in actions)}; got {op.eta})")
    for eta, a in zip(op.eta, actions, strict=True):
        if not (math.isfinite(eta) and eta >= 0) or 4 * eta > a.hi - a.lo:
            raise ConfigError(f"{key}.eta: {a.name} half-width {eta} must be >= 0 and the "
                              f"2 eta box no wider than the range [{a.lo:g}, {a.hi:g}]")
    if op.samples < 0:
        raise ConfigError(f"{key}.samples: must be >= 0 (got {op.samples})")
    if op.inset_points < 2:
        raise ConfigError(f"{key}.inset_points: must be >= 2 (got {op.inset_points})")
    return op


@dataclass(frozen=True)
class Plan:
    """All runs one invocation makes: the main model(s), and the energy sweep's variants."""

    main: tuple[RunSpec, ...]  # one model, or the models of ``compare``
    labels: tuple[str, ...]  # the main runs' names: compare.models keys, or the model's name
    sweep: tuple[RunSpec, ...]  # the sweep model at each energy (empty: no sweep)
    sweep_config: SweepConfig
    resolution: tuple[tuple[str, int, RunSpec], ...] = ()  # (label, grid, spec) of the study
    pso: PSOConfig | None = None  # an optimization run (checked; None: no optimization)
    # the main model on the PSO's fitness grid (pso.grid per axis unless grid_split sets it)
    fitness: RunSpec | None = None
    switches: tuple[tuple[str, str, RunSpec], ...] = ()  # (label, variant, spec) of the study
    stages: tuple[ExtraStage, ...] = ()  # the stages the run adds, per model

    @property
    def all(self) -> tuple[RunSpec, ...]:
        return (self.main + self.sweep + tuple(spec for _, _, spec in self.resolution)
                + tuple(spec for _, _, spec in self.switches))


def resolve_plan(cfg: DictConfig) -> Plan:
    """Check everything an invocation will compute before anything runs (SPEC §8)."""
    compare = cfg.compare.models
    models = {name: compare[name] for name in compare} if compare else {
        cfg.model.name: cfg.model}
    labels = list(models)
    main = []
    for name in labels:
        sub = cfg.copy()
        sub.model = models[name]
        main.append(resolve(sub))
    resolution = resolution_specs(list(cfg.resolution.grids), labels, main)
    switches = switch_specs(cfg, models)
    sweep = SweepConfig(**OmegaConf.to_container(cfg.sweep, resolve=True))
    variants: list[RunSpec] = []
    if sweep.enabled:
        base = resolve(cfg)
        energy = base.dynamics.energy
        if energy is None:
            raise ConfigError(f"sweep.energies_J: model '{base.model}' has no energy parameter")
        if not sweep.energies_J:
            raise ConfigError("sweep.energies_J: empty; give at least one energy")
        if sweep.mode not in ("invariant", "one_step"):
            raise ConfigError(f"sweep.mode: unknown mode '{sweep.mode}' (invariant, one_step)")
        _checked_robust(cfg, list(base.axes), [sweep.eta_deg], "sweep.eta_deg")
        for value in sweep.energies_J:
            params = dataclasses.replace(base.params, **{energy: float(value)})
            problems = base.dynamics.check(params)
            if problems:
                raise ConfigError(problems[0].replace("model.energy", "sweep.energies_J"))
            variants.append(dataclasses.replace(base, params=params))
    pso = _checked_pso(cfg, main[0]) if cfg.pso.enabled else None
    fitness = fitness_spec(main[0], pso, dict(cfg.grid_split)) if pso is not None else None
    if pso is not None and (compare or sweep.enabled):
        raise ConfigError("pso.enabled: an optimization runs alone (no compare.models, no sweep)")
    if pso is not None and switches:
        raise ConfigError("switches.variants: an optimization runs alone (no switch study)")
    return Plan(tuple(main), tuple(labels), tuple(variants), sweep, tuple(resolution), pso,
                fitness, tuple(switches), extra_stages(cfg))


@dataclass(frozen=True)
class ExtraStage:
    """A stage a run adds (``stages.<label>``): its class and parameters."""

    label: str
    target: type
    params: dict[str, Any]


STAGE_MEMBERS = ("name", "version", "content", "compute", "layout", "write", "read", "summary")


def extra_stages(cfg: DictConfig) -> tuple[ExtraStage, ...]:
    """The configured ``stages``, imported and checked against the stage contract."""
    out = []
    for label, entry in OmegaConf.to_container(cfg.stages, resolve=True).items():
        key = f"stages.{label}"
        if not isinstance(entry, dict) or not isinstance(entry.get("target"), str):
            raise ConfigError(f"{key}: expected a mapping with target: 'module:Class' "
                              f"and the stage's parameters (got {entry})")
        params = {k: v for k, v in entry.items() if k != "target"}
        module, _, name = entry["target"].partition(":")
        try:
            target = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError, ValueError) as exc:
            raise ConfigError(f"{key}.target: cannot import '{entry['target']}' "
                              f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
        missing = [m for m in STAGE_MEMBERS if m not in dir(target)]
        if not isinstance(target, type) or missing:
            raise ConfigError(f"{key}.target: '{entry['target']}' does not keep the stage "
                              f"contract (missing: {', '.join(missing) or 'a class'})")
        if label in ("transition", "viable", "robust", "bifurcation", "operating_point",
                     "figures"):
            raise ConfigError(f"{key}: '{label}' is a built-in stage's name; choose another")
        out.append(ExtraStage(str(label), target, params))
    return tuple(out)


def fitness_spec(spec: RunSpec, pso: PSOConfig, split: dict[str, int]) -> RunSpec:
    """``spec`` on the PSO's fitness grid: ``pso.grid`` points per axis, unless ``grid_split``
    sets the axis (e.g. the monoped's 10 x 10 x 40 x 40)."""
    axes = tuple(dataclasses.replace(a, n=int(split.get(a.name, pso.grid))) for a in spec.axes)
    n_points = math.prod(a.n for a in axes)
    if n_points > MAX_POINTS:
        shape = " x ".join(str(a.n) for a in axes)
        raise ConfigError(f"pso.grid: the fitness grid {shape} = {n_points:.3g} points is more "
                          f"than {MAX_POINTS:.0e}")
    return dataclasses.replace(spec, axes=axes)


def switch_specs(cfg: DictConfig, models: dict[str, Any]) -> list[tuple[str, str, RunSpec]]:
    """(label, variant, spec) of the switch study: every main model with each variant's model
    settings and grid split merged into its own config (checked like any run)."""
    out = []
    for variant, change in cfg.switches.variants.items():
        change = change or {}
        if str(variant) == "default":
            raise ConfigError("switches.variants.default: the name of the main runs' row; "
                              "choose another")
        if not isinstance(change, DictConfig | dict):
            raise ConfigError(f"switches.variants.{variant}: expected a mapping with model "
                              f"and/or grid_split (got {change})")
        extra = set(change) - {"model", "grid_split"}
        if extra:
            raise ConfigError(f"switches.variants.{variant}: unknown key {sorted(extra)[0]} "
                              "(expected model, grid_split)")
        for label, model in models.items():
            sub = cfg.copy()
            try:
                sub.model = OmegaConf.merge(model, change.get("model") or {})
                if change.get("grid_split") is not None:
                    sub.grid_split = change["grid_split"]
            except OmegaConfBaseException as exc:
                raise ConfigError(f"switches.variants.{variant}: "
                                  f"{str(exc).splitlines()[0]}") from None
            try:
                out.append((label, str(variant), resolve(sub)))
            except ConfigError as exc:
                raise ConfigError(f"switches.variants.{variant}: {exc}") from None
    return out


def resolution_specs(grids: list[int], labels: list[str], main: list[RunSpec]
                     ) -> list[tuple[str, int, RunSpec]]:
    """(label, grid, spec) of the resolution study: every main run at every grid."""
    out = []
    for grid in grids:
        if not isinstance(grid, int) or grid < 2:
            raise ConfigError(f"resolution.grids: every grid must be an integer >= 2 (got {grid})")
        for label, spec in zip(labels, main, strict=True):
            axes = tuple(dataclasses.replace(a, n=grid) for a in spec.axes)
            if math.prod(a.n for a in axes) > MAX_POINTS:
                raise ConfigError(f"resolution.grids: grid {grid} has more than "
                                  f"{MAX_POINTS:.0e} points")
            out.append((label, grid, dataclasses.replace(spec, axes=axes)))
    return out


def _checked_pso(cfg: DictConfig, spec: RunSpec) -> PSOConfig:
    pso = PSOConfig(**OmegaConf.to_container(cfg.pso, resolve=True))
    vectors = {f.name for f in dataclasses.fields(spec.params)
               if isinstance(getattr(spec.params, f.name), tuple)}
    current = getattr(spec.params, pso.parameter) if pso.parameter in vectors else None
    if current is None:
        raise ConfigError(f"pso.parameter: model '{spec.model}' has no vector parameter "
                          f"'{pso.parameter}' to optimize")
    if len(pso.box) != len(current):
        raise ConfigError(f"pso.box: needs one [lo, hi] per component of model.{pso.parameter} "
                          f"({len(current)}; got {len(pso.box)})")
    for name, bounds in pso.box.items():
        if len(bounds) != 2 or not all(math.isfinite(v) for v in bounds) or not (
                bounds[0] < bounds[1]):
            raise ConfigError(f"pso.box.{name}: expected [lo, hi] with lo < hi, both finite "
                              f"(got {bounds})")
    for key, v, least in (("particles", pso.particles, 1), ("grid", pso.grid, 2),
                          ("max_iter", pso.max_iter, 1)):
        if v < least:
            raise ConfigError(f"pso.{key}: must be >= {least} (got {v})")
    if pso.seed < 0:
        raise ConfigError(f"pso.seed: must be >= 0 (got {pso.seed})")
    if not (math.isfinite(pso.tol) and pso.tol >= 0):
        raise ConfigError(f"pso.tol: must be finite and >= 0 (got {pso.tol})")
    for label, value in pso.designs.items():
        if len(value) != len(current):
            raise ConfigError(f"pso.designs.{label}: needs {len(current)} values (got {value})")
        problems = spec.dynamics.check(dataclasses.replace(
            spec.params, **{pso.parameter: tuple(float(v) for v in value)}))
        if problems:
            raise ConfigError(f"pso.designs.{label}: {problems[0]}")
    for kv in pso.linear_kv:
        if not (math.isfinite(kv) and kv > 0):
            raise ConfigError(f"pso.linear_kv: every stiffness must be finite and > 0 (got {kv})")
    return pso


def _checked_robust(cfg: DictConfig, axes: list[Axis], levels: list[float] | None = None,
                    key: str = "robust.eta_deg") -> RobustConfig:
    robust = RobustConfig(**OmegaConf.to_container(cfg.robust, resolve=True))
    for mode in robust.modes:
        if mode not in ("invariant", "one_step"):
            raise ConfigError(f"robust.modes: unknown mode '{mode}' (invariant, one_step)")
    levels = robust.eta_deg if levels is None else levels
    actions = [a for a in axes if a.role == "action"]
    if levels and len(actions) != 1:
        raise ConfigError(f"{key}: needs a model with one action axis "
                          f"(this one has {len(actions)})")
    try:
        robust.boxes = [[float(v) for v in box] for box in robust.boxes]
    except (TypeError, ValueError):
        raise ConfigError(f"robust.boxes: expected a list of lists of numbers "
                          f"(got {robust.boxes})") from None
    checks = [(key, [eta]) for eta in levels]
    if key == "robust.eta_deg":
        checks += [("robust.boxes", box) for box in robust.boxes]
    for where, box in checks:
        if len(box) != len(actions):
            raise ConfigError(f"{where}: {box} needs one half-width per action axis "
                              f"({', '.join(a.name for a in actions)})")
        for eta, axis in zip(box, actions, strict=True):
            if not math.isfinite(eta) or eta < 0:
                raise ConfigError(f"{where}: noise must be finite and >= 0 (got {eta})")
            if 2 * eta > axis.hi - axis.lo:
                raise ConfigError(f"{where}: a noise box of +-{eta} is wider than the "
                                  f"{axis.name} range [{axis.lo}, {axis.hi}]")
    return robust


def check_scheduler(address: str | None, timeout: float = 5.0) -> None:
    """Prove a TCP scheduler address accepts connections, before a run creates any store (a
    refused port would otherwise surface only when the run connects, after its templates)."""
    if not address or "://" not in address:
        return  # null: the embedded cluster; no scheme: resolve's message
    scheme = address.split("://", 1)[0]
    if scheme not in ("tcp", "tls"):
        return  # not a plain TCP transport (inproc, ucx, ...): left to Dask
    try:
        url = urlsplit(address)
        host, port = url.hostname, url.port or 8786
    except ValueError:
        host = None
    if not host:
        raise ConfigError(f"cluster.address: expected tcp://HOST:PORT (got '{address}')")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise ConfigError(f"cluster.address: cannot connect to {address} within {timeout:g} s "
                          f"({type(exc).__name__}: {exc})".splitlines()[0]) from None


def _checked_store_root(root: str) -> str:
    """Absolute local path (or the URL as given), after proving it is writable."""
    if "://" not in root:
        root = os.path.abspath(root)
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
    worker.join(STORE_PROBE_TIMEOUT_S)
    if not failure:
        raise ConfigError(f"store.root: cannot write to '{root}' (no answer within "
                          f"{STORE_PROBE_TIMEOUT_S:g} s: is the endpoint reachable?)")
    if failure[0] is not None:
        exc = failure[0]
        raise ConfigError(
            f"store.root: cannot write to '{root}' ({type(exc).__name__}: {exc})") from None
    return root
