"""The plan of an invocation: every model run it makes (:class:`RunSpec`), checked and
frozen before anything is computed: the main model(s), the energy sweep's energies, the
resolution study's grids, the switch study's variants and the optimization's fitness grid.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline.config import registry
from pipeline.config.schema import (
    ConfigError,
    PSOConfig,
    SweepConfig,
)
from pipeline.config.spec import RunContext, RunSpec
from pipeline.engine import checks
from pipeline.engine.checks import MAX_POINTS, ExtraStage, checked_refine

_ABSENT = object()
LABEL = re.compile(r"[A-Za-z0-9_.-]+")  #: what a model's label in compare.models may be


def resolve(cfg: DictConfig) -> RunSpec:
    """Check a composed config and freeze it; raises ConfigError on bad input."""
    try:
        return _resolve(cfg)
    except OmegaConfBaseException as exc:  # e.g. a missing value: still one line
        raise ConfigError(f"{getattr(exc, 'full_key', '') or 'config'}: {exc}".splitlines()[0]
                          ) from None


def _resolve(cfg: DictConfig) -> RunSpec:
    spec = checks.checked_spec(cfg)
    for stage in registry.stages():
        if stage.applies(spec, spec.stage_settings(stage.name)):
            stage.check(spec, spec.stage_settings(stage.name))
    return spec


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
    #: the switch study's variants as configured: label -> its changes
    switch_variants: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: the parameter scan: its keys with their values, and per point (values, spec)
    scan_axes: dict[str, tuple[Any, ...]] = dataclasses.field(default_factory=dict)
    scan: tuple[tuple[tuple[Any, ...], RunSpec], ...] = ()

    @property
    def context(self) -> RunContext:
        """Where and how the invocation runs (every spec of the plan shares it)."""
        return self.main[0].context

    @property
    def all(self) -> tuple[RunSpec, ...]:
        return (self.main + self.sweep + tuple(spec for _, _, spec in self.resolution)
                + tuple(spec for _, _, spec in self.switches)
                + tuple(spec for _, spec in self.scan))

    def distinct_maps(self) -> list[RunSpec]:
        """One spec per distinct transition map (model, axes, parameters) of the plan."""
        return list({repr((s.model, s.axes, s.params)): s for s in self.all}.values())

    def grid_points(self) -> int:
        """The grid points of every distinct transition map this invocation plans."""
        return sum(math.prod(spec.grid.shape) for spec in self.distinct_maps())

    def store_bytes(self) -> int:
        """An upper bound of what this invocation's stores take, uncompressed: per distinct
        grid, the transition map (next state, outcome, diagnostics: float64 / int8 per point)
        and the grid-sized derived arrays (Q_V, each robust set, each mode's margin)."""
        total = 0
        for spec in self.distinct_maps():
            points = math.prod(spec.grid.shape)
            per_point = 8 * spec.grid.n_state + 1 + 8 * len(spec.dynamics.diagnostics)
            n_levels = len(spec.robust.eta) + len(spec.robust.boxes)
            per_point += 1 + len(spec.robust.modes) * (n_levels + 8)
            total += points * per_point
        return total


def resolve_plan(cfg: DictConfig) -> Plan:
    """Check everything an invocation will compute before anything runs."""
    compare = cfg.compare.models
    models = {name: compare[name] for name in compare} if compare else {
        cfg.model.name: cfg.model}
    labels = [str(label) for label in models]
    for label in labels:  # a label names the model's run directory: a plain name only
        if not LABEL.fullmatch(label) or label in (".", ".."):
            raise ConfigError(f"compare.models: '{label}' is not a plain name (letters, digits, "
                              "'_', '-', '.'); it names the model's directory in the run's")
    main = []
    for name in labels:
        sub = cfg.copy()
        sub.model = models[name]
        main.append(resolve(sub))
    refine = checked_refine("resolution.refine", cfg.resolution.refine)
    resolution = resolution_specs(list(cfg.resolution.grids), labels, main, refine)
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
        twice = sorted({e for e in sweep.energies_J if sweep.energies_J.count(e) > 1})
        if twice:
            raise ConfigError(f"sweep.energies_J: {', '.join(f'{e:g}' for e in twice)} given "
                              "twice (each energy once)")
        if not all(math.isfinite(v) and v > 0 for v in sweep.speeds_mps):
            raise ConfigError(f"sweep.speeds_mps: every isoline speed must be finite and > 0 "
                              f"(got {sweep.speeds_mps})")
        if sweep.mode not in ("invariant", "one_step"):
            raise ConfigError(f"sweep.mode: unknown mode '{sweep.mode}' (invariant, one_step)")
        if sweep.eta_deg is not None:  # the earlier, degrees-only name
            sweep.eta = checks.degrees_alias(sweep.eta_deg, "sweep.eta_deg",
                                             list(base.grid.action_axes))
            sweep.eta_deg = None
        checks.checked_robust(cfg, list(base.axes), [sweep.eta], "sweep.eta")
        for value in sweep.energies_J:
            params = dataclasses.replace(base.params, **{energy: float(value)})
            problems = base.dynamics.check(params)
            if problems:
                raise ConfigError(problems[0].replace("model.energy", "sweep.energies_J"))
            variants.append(dataclasses.replace(base, params=params))
    one_state = [s for s in main if len(s.grid.state_axes) == 1]
    if compare and len(one_state) == len(main) and len({s.grid.shape for s in main}) > 1:
        grids = ", ".join(f"{lab} {s.grid.shape}" for lab, s in zip(labels, main, strict=True))
        raise ConfigError("compare.models: the side-by-side comparison needs every model on "
                          f"the same grid (got {grids})")
    stages = checks.extra_stages(cfg)
    for added in stages:  # a built-in added stage checks its settings against each model
        check = getattr(added.target, "checked", None)
        if check is not None:
            for spec in main:
                check(**added.params, n_actions=len(spec.grid.action_axes))
    pso, fitness = checks.checked_pso(cfg, main[0]) if cfg.pso.enabled else (None, None)
    scan_axes, scan = scan_specs(cfg)
    if scan and (compare or pso is not None):
        raise ConfigError("scan.over: a parameter scan varies one model (no compare.models, "
                          "no optimization)")
    if pso is not None and (compare or sweep.enabled):
        raise ConfigError("pso.enabled: an optimization runs alone (no compare.models, no sweep)")
    if pso is not None and switches:
        raise ConfigError("switches.variants: an optimization runs alone (no switch study)")
    return Plan(tuple(main), tuple(labels), tuple(variants), sweep, tuple(resolution), pso,
                fitness, tuple(switches), stages,
                OmegaConf.to_container(cfg.switches.variants, resolve=True),
                scan_axes, tuple(scan))


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested keys joined by '.' (``+scan.over.stiffness.0=[...]`` nests a vector's index)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def scan_specs(cfg: DictConfig) -> tuple[dict[str, tuple[Any, ...]],
                                         list[tuple[tuple[Any, ...], RunSpec]]]:
    """The parameter scan's keys with their values, and (values, spec) of every point of their
    product (the last key varying fastest), each checked like an ordinary run of the model
    with those values (``model.<key>=<value>``)."""
    over = _flat(OmegaConf.to_container(cfg.scan.over, resolve=True) or {})
    axes: dict[str, tuple[Any, ...]] = {}
    for key, values in over.items():
        where = f"scan.over.{key}"
        if key in ("name", "module") or key.split(".")[0] == "axes":
            raise ConfigError(f"{where}: not a model parameter (a scan varies the model's "
                              "parameters; the grid is resolution.grids' job)")
        if OmegaConf.select(cfg.model, key, default=_ABSENT) is _ABSENT:
            known = ", ".join(k for k in cfg.model if k not in ("name", "module", "axes"))
            raise ConfigError(f"{where}: model '{cfg.model.name}' has no parameter '{key}' "
                              f"(has: {known}; a vector's component as <key>.<index>)")
        values = values if isinstance(values, list) else [values]
        if not values:
            raise ConfigError(f"{where}: no values; give at least one")
        if not all(isinstance(v, int | float | str | bool) for v in values):
            raise ConfigError(f"{where}: every value must be a number or a word (got "
                              f"{values}; a vector's component as <key>.<index>)")
        twice = sorted({str(v) for v in values if values.count(v) > 1})
        if twice:
            raise ConfigError(f"{where}: {', '.join(twice)} given twice (each value once)")
        axes[key] = tuple(values)
    points: list[tuple[tuple[Any, ...], RunSpec]] = []
    for combo in itertools.product(*axes.values()) if axes else ():
        sub = cfg.copy()
        sub.scan.over = {}
        try:
            for key, value in zip(axes, combo, strict=True):
                OmegaConf.update(sub.model, key, value, merge=False)
        except OmegaConfBaseException as exc:
            raise ConfigError(f"scan.over: {str(exc).splitlines()[0]}") from None
        try:
            points.append((combo, resolve(sub)))
        except ConfigError as exc:
            named = ", ".join(f"{k}={v}" for k, v in zip(axes, combo, strict=True))
            raise ConfigError(f"scan.over ({named}): {exc}") from None
    return axes, points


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


def resolution_specs(grids: list[int], labels: list[str], main: list[RunSpec],
                     refine: int | None = None) -> list[tuple[str, int, RunSpec]]:
    """(label, grid, spec) of the resolution study: every main run at every grid (its map
    refined with k = ``refine``; None: as the main run's)."""
    out = []
    for grid in grids:
        if not isinstance(grid, int) or grid < 2:
            raise ConfigError(f"resolution.grids: every grid must be an integer >= 2 (got {grid})")
        for label, spec in zip(labels, main, strict=True):
            regridded = spec.on_grid(grid)
            if math.prod(a.n for a in regridded.axes) > MAX_POINTS:
                raise ConfigError(f"resolution.grids: grid {grid} has more than "
                                  f"{MAX_POINTS:.0e} points")
            if refine is not None:
                regridded = dataclasses.replace(regridded, transition=dataclasses.replace(
                    regridded.transition, refine=refine))
            out.append((label, grid, regridded))
    return out
